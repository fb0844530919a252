"""ament_python package; also installs with plain `pip install -e` (no ROS 2 needed)."""
from glob import glob

from setuptools import find_packages, setup

package_name = "hybrid_team_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={package_name: ["models/data/*.yaml", "models/data/*.urdf",
                                "transport/interfaces/*/msg/*.msg"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/urdf", glob("hybrid_team_control/models/data/*.urdf")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
        ("share/" + package_name + "/scenarios", glob("scenarios/*.yaml")),
    ],
    install_requires=["setuptools", "numpy", "scipy", "PyYAML", "pin", "numba"],
    zip_safe=False,
    maintainer="maintainers",
    maintainer_email="maintainers@users.noreply.hybridteam.example",
    description="Hybrid-team formation control: models, offline design, controller nodes",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "agent_controller = hybrid_team_control.nodes.agent_controller:main",
            "leader_reference = hybrid_team_control.nodes.leader_reference:main",
        ],
    },
)
