"""ament_python package; also installs with plain `pip install` / `pip install -e` (no ROS 2 needed).

Besides the Python packages, the data a run needs is installed under `share/hybrid_team_control/`
and found at run time through the ament index or the install prefix (`hybrid_team_control.resources`):
scenarios, the robot URDFs, and the repository's `design/` folder (`paper.yaml` and the
certified gains `design/gains/`), so that a scenario's relative `gains: {dir: design/gains}` resolves
against the installed share directory as it does against the repository root.

`design/` lies outside this package's folder. Relative `../../../design/...` entries in `data_files`
would make colcon's `--symlink-install` place symlinks outside its build base, so the design files
are added by the `install_data` step below instead (a plain install: colcon without
`--symlink-install`, `pip install`, the Docker image). A symlink install runs from the source tree,
where the checkout's design/ is found directly.
"""
import os
from glob import glob

from setuptools import find_packages, setup
from distutils.command.install_data import install_data  # noqa: I100 - setuptools' distutils (imported above)

package_name = "hybrid_team_control"
HERE = os.path.dirname(os.path.realpath(__file__))   # the source folder, also when colcon symlinks setup.py


def design_dir() -> str:
    """The repository's design/ folder (gains and paper.yaml): $HYBRID_TEAM_DESIGN_DIR, else the
    nearest ancestor of this package holding design/gains/*.npz and design/paper.yaml (the checkout:
    ros_ws/src/<pkg> -> ../../../design; the Docker workspace keeps the same layout)."""
    env = os.environ.get("HYBRID_TEAM_DESIGN_DIR")
    cands = [env] if env else []
    d = HERE
    while os.path.dirname(d) != d:
        d = os.path.dirname(d)
        cands.append(os.path.join(d, "design"))
    for c in cands:
        if glob(os.path.join(c, "gains", "*.npz")) and os.path.isfile(os.path.join(c, "paper.yaml")):
            return c
    raise SystemExit(f"{package_name}/setup.py: no design folder with gains/*.npz and paper.yaml "
                     f"(set HYBRID_TEAM_DESIGN_DIR); tried: {', '.join(cands)}")


def design_files() -> list:
    """(destination, [absolute sources]) of the design data, as data_files entries."""
    d = design_dir()
    share = "share/" + package_name + "/design"
    return [
        (share, [os.path.join(d, "paper.yaml")]),
        (share + "/gains", sorted(glob(os.path.join(d, "gains", "*.npz"))
                                  + glob(os.path.join(d, "gains", "README.md")))),
    ]


class install_data_and_design(install_data):  # noqa: N801 - a setuptools command name
    """install_data, plus the design files of `design_files` into share/hybrid_team_control/design."""

    def run(self):
        super().run()
        for dest, sources in design_files():
            target = os.path.join(self.install_dir, dest)     # install_dir: --root already applied
            self.mkpath(target)
            for src in sources:
                out, _ = self.copy_file(src, target)
                self.outfiles.append(out)


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "tests", "tests.*"]),
    package_data={package_name: ["models/data/*.yaml", "models/data/*.urdf",
                                 "transport/interfaces/README.md", "transport/interfaces/*/msg/*.msg"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/scenarios", sorted(glob("scenarios/*.yaml"))),
        ("share/" + package_name + "/urdf", sorted(glob(package_name + "/models/data/*.urdf"))),
    ],
    cmdclass={"install_data": install_data_and_design},
    install_requires=["setuptools", "numpy", "scipy", "PyYAML", "pin", "numba"],
    extras_require={"design": ["cvxpy", "cvxopt"], "dds": ["cyclonedds"]},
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
