"""ament_python package; also installs with plain `pip install -e` (no ROS 2 needed). Installs the
system launch files (launch/*.launch.py) into share/hybrid_team_sim/launch: this package depends
on every package they start."""
from glob import glob

from setuptools import find_packages, setup

package_name = "hybrid_team_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools", "numpy", "scipy", "PyYAML", "matplotlib", "hybrid_team_control"],
    zip_safe=False,
    maintainer="maintainers",
    maintainer_email="maintainers@users.noreply.hybridteam.example",
    description="Hybrid-team plant simulator, recorder, replay and the hybrid-team CLI",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "hybrid-team = hybrid_team_sim.cli:main",
            "plant_simulator = hybrid_team_sim.nodes.plant_simulator:main",
            "recorder = hybrid_team_sim.nodes.recorder:main",
            "replay = hybrid_team_sim.nodes.replay:main",
            "visualizer = hybrid_team_sim.nodes.visualizer:main",
        ],
    },
)
