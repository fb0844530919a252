"""Packaging: the plain (non-symlink) colcon build of the whole workspace, as the Docker image and a
ROS 2 user do it, against the ROS 2 wheels of this venv as the ROS prefix.

1. `docker/build_workspace.sh` -- the one build recipe, also what docker/Dockerfile RUNs -- builds
   all three packages of `ros_ws/src` with colcon into a temporary directory: hybrid_team_msgs
   (ament_cmake + rosidl, against the venv as CMAKE_PREFIX_PATH = AMENT_PREFIX_PATH, with
   `ros_ws/tools/pip_wheels_fixup.cmake`; design/NOTES.md "ROS 2 from PyPI") and hybrid_team_control,
   hybrid_team_sim (ament_python). Once per module (the rosidl build takes 30-100 s here).
2. The result has the ROS 2 layout `ros2 run` / `ros2 launch` / the ament index rely on:
   `<install>/<pkg>/lib/<pkg>/<executable>`, the ament index marker, `share/<pkg>/package.xml`, the
   launch files, scenarios, URDF, the design file and gains under `share/hybrid_team_control/`, the
   .msg files and the generated Python package of hybrid_team_msgs; every module of the source tree
   is installed (`missing_modules`; a subpackage without `__init__.py` is reported, checked on a
   copy with `models/` stripped to its data, the bug of issue 13).
3. Sourced the ROS 2 way (`. install/local_setup.sh`, outside the repository, no PYTHONPATH into
   it), every module imports from the install, the data is found through the ament index, and the
   messages import from the colcon-built hybrid_team_msgs.
4. Nothing is written into the repository.
5. The Dockerfile runs exactly this script (no other colcon call, no --symlink-install), its pip
   set is the lock minus what apt provides, and both package.xml declare a rosdep key (or name the
   pip-only package) for every third-party import of their sources.
6. The editable install made by `./run` (`pip install -e`) exposes the console scripts.
"""
from __future__ import annotations

import ast
import filecmp
import importlib.metadata
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros_ws" / "src"
VENV = Path(sys.prefix)
BUILD_SCRIPT = REPO / "docker" / "build_workspace.sh"
DOCKERFILE = REPO / "docker" / "Dockerfile"
PYVER = f"python{sys.version_info.major}.{sys.version_info.minor}"
PY_PACKAGES = ("hybrid_team_control", "hybrid_team_sim")
ALL_PACKAGES = ("hybrid_team_msgs", *PY_PACKAGES)

EXECUTABLES = {
    "hybrid_team_control": ["agent_controller", "leader_reference"],
    "hybrid_team_sim": ["hybrid-team", "plant_simulator", "recorder", "replay", "visualizer"],
}

# name -> "module:function" as declared in the setup.py files
CONSOLE_SCRIPTS = {
    "hybrid-team": ("hybrid_team_sim", "hybrid_team_sim.cli:main"),
    "agent_controller": ("hybrid_team_control", "hybrid_team_control.nodes.agent_controller:main"),
    "plant_simulator": ("hybrid_team_sim", "hybrid_team_sim.nodes.plant_simulator:main"),
}

GAINS = ("leader_hinf.npz", "leader_h2.npz", "follower_hinf.npz", "follower_h2.npz")

# environment that must not leak from an outer workspace / ROS install into a build or a probe
LEAKY_ENV = {"AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH", "PYTHONPATH",
             "HYBRID_TEAM_INTERFACES_PATH", "HYBRID_TEAM_DESIGN_DIR", "HYBRID_TEAM_BACKEND",
             "COVERAGE_PROCESS_START"}

_ARTEFACT_NAMES = {"build", "install", "log", "dist"}


# ----------------------------------------------------------------------------- shared helpers
def source_modules(pkg: str) -> list:
    """Every module the source tree of `pkg` has (dotted names), from the .py files under its
    package folder: what an install must contain."""
    root = SRC / pkg
    out = []
    for f in sorted((root / pkg).rglob("*.py")):
        if "__pycache__" in f.parts:
            continue
        rel = f.relative_to(root).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(".".join(parts))
    return out


def missing_modules(site: Path, pkg: str) -> list:
    """Modules of the source tree of `pkg` that the install under `site` (a site-packages folder)
    lacks, counting a package only with its __init__.py (a folder without one is not a package)."""
    missing = []
    for mod in source_modules(pkg):
        p = site / mod.replace(".", "/")
        if not ((p / "__init__.py").is_file() or p.with_suffix(".py").is_file()):
            missing.append(mod)
    return missing


def clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in LEAKY_ENV}
    env.update({k: str(v) for k, v in extra.items()})
    return env


PROBE = r'''
"""Import every module named on the command line; report where each and the data came from."""
import importlib, json, sys
from pathlib import Path
out = {"modules": {}, "errors": {}}
for name in json.loads(sys.argv[1]):
    try:
        out["modules"][name] = importlib.import_module(name).__file__
    except Exception as exc:                      # noqa: BLE001 - reported, the test fails on it
        out["errors"][name] = f"{type(exc).__name__}: {exc}"
if not out["errors"]:
    from hybrid_team_control import resources
    from hybrid_team_control.runtime.scenario import load_scenario
    from hybrid_team_control.transport import msg_defs
    from hybrid_team_sim.demo import default_scenario
    out["share_dir"] = str(resources.share_dir())
    out["source_roots"] = [str(p) for p in resources.source_roots()]
    out["default_scenario"] = str(default_scenario())
    out["gains_dir"] = str(load_scenario(default_scenario()).gains_dir)
    out["msg_file"] = str(msg_defs.find_msg_file("hybrid_team_msgs/msg/AgentStateArray"))
    out["sys_path"] = sys.path
    if len(sys.argv) > 2 and sys.argv[2] == "msgs":
        import hybrid_team_msgs.msg as m
        m.AgentState()
        out["msgs_file"] = m.__file__
print("PROBE " + json.dumps(out))
'''


def run_probe(probe_dir: Path, modules: list, cmd_prefix: list, env: dict, cwd: Path, *extra) -> dict:
    """Run PROBE (written into probe_dir) under `cmd_prefix` (e.g. a shell sourcing a setup file);
    return its report."""
    script = probe_dir / "probe.py"
    script.write_text(PROBE)
    argv = [*cmd_prefix, sys.executable, str(script), json.dumps(modules), *extra]
    proc = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=300, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("PROBE ")]
    assert proc.returncode == 0 and lines, (
        f"probe failed ({proc.returncode})\n$ {' '.join(argv)}\n--- stdout ---\n{proc.stdout[-4000:]}\n"
        f"--- stderr ---\n{proc.stderr[-4000:]}")
    return json.loads(lines[-1][len("PROBE "):])


def _build_artefacts() -> set:
    """Build output that colcon/setuptools/CMake could leave in the source tree."""
    found = {REPO / name for name in _ARTEFACT_NAMES if (REPO / name).exists()}
    found |= {REPO / "ros_ws" / name for name in _ARTEFACT_NAMES if (REPO / "ros_ws" / name).exists()}
    for root, dirs, files in os.walk(SRC):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for d in dirs:
            if d in _ARTEFACT_NAMES or d.endswith(".egg-info"):
                found.add(Path(root) / d)
        for f in files:
            if f in ("CMakeCache.txt", "install_manifest.txt"):
                found.add(Path(root) / f)
    return found


# ----------------------------------------------------------------------------- the colcon build
@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """Run docker/build_workspace.sh once for the module; return (install base, artefacts left in
    the repository, seconds)."""
    base = tmp_path_factory.mktemp("colcon")
    assert REPO not in base.parents
    env = clean_env(
        AMENT_PREFIX_PATH=VENV, CMAKE_PREFIX_PATH=VENV,      # the venv as the ROS 2 prefix
        PYTHON=sys.executable,
        COLCON_HOME=base / "colcon_home",                    # ignore any user defaults.yaml
        PYTHONDONTWRITEBYTECODE="1",
    )
    cmd = ["bash", str(BUILD_SCRIPT), str(SRC), str(base / "build"), str(base / "install")]
    before = _build_artefacts()
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=base, env=env, capture_output=True, text=True, timeout=900, check=False)
    seconds = time.monotonic() - t0
    leftovers = _build_artefacts() - before
    assert proc.returncode == 0, (
        f"colcon build failed ({proc.returncode})\n$ {' '.join(cmd)}\n"
        f"--- stdout ---\n{proc.stdout[-6000:]}\n--- stderr ---\n{proc.stderr[-6000:]}")
    for pkg in ALL_PACKAGES:
        assert f"Finished <<< {pkg}" in proc.stdout, proc.stdout[-3000:]
    return base / "install", leftovers, seconds


@pytest.mark.parametrize("pkg", sorted(EXECUTABLES))
def test_colcon_build_ros2_layout(workspace, pkg):
    install, _, _ = workspace
    # colcon's default isolated layout: one prefix per package
    prefix = install / pkg
    assert prefix.is_dir(), sorted(p.name for p in install.iterdir())
    assert (install / "setup.sh").is_file() and (install / "local_setup.sh").is_file()

    lib = prefix / "lib" / pkg
    assert sorted(p.name for p in lib.iterdir()) == sorted(EXECUTABLES[pkg])
    for name in EXECUTABLES[pkg]:
        exe = lib / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe
        head = exe.read_text()[:500]
        # bound to this venv's interpreter (colcon runs setup.py with its own sys.executable)
        assert head.startswith("#!") and str(Path(sys.executable).parent) in head, head

    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
    assert (prefix / "share" / pkg / "package.xml").read_bytes() == (SRC / pkg / "package.xml").read_bytes()
    # the Python package itself, complete (a subpackage without __init__.py is missing here)
    site = prefix / "lib" / PYVER / "site-packages"
    assert (site / pkg / "__init__.py").is_file(), sorted(p.name for p in site.iterdir())
    assert missing_modules(site, pkg) == []
    assert not list(site.glob("*.egg-link")) and not list(site.glob("__editable__*"))


def test_colcon_build_installs_the_data_under_share(workspace):
    install, _, _ = workspace
    share = install / "hybrid_team_control" / "share" / "hybrid_team_control"
    src = SRC / "hybrid_team_control"
    sim_share = install / "hybrid_team_sim" / "share" / "hybrid_team_sim"
    assert sorted(p.name for p in (sim_share / "launch").glob("*.py")) == \
        sorted(p.name for p in (SRC / "hybrid_team_sim" / "launch").glob("*.launch.py"))
    assert {"paper_scenario.launch.py", "scenario.launch.py"} <= {p.name for p in (sim_share / "launch").iterdir()}
    assert not (share / "launch").exists()          # the launch files are hybrid_team_sim's
    assert sorted(p.name for p in (share / "scenarios").iterdir()) == sorted(p.name for p in (src / "scenarios").glob("*.yaml"))
    assert (share / "urdf" / "biped.urdf").read_bytes() == (src / "hybrid_team_control/models/data/biped.urdf").read_bytes()
    assert (share / "design" / "paper.yaml").read_bytes() == (REPO / "design/paper.yaml").read_bytes()
    for name in GAINS:
        assert filecmp.cmp(share / "design" / "gains" / name, REPO / "design" / "gains" / name, shallow=False), name
    # the package data the models load through importlib.resources
    site = install / "hybrid_team_control" / "lib" / PYVER / "site-packages" / "hybrid_team_control"
    for rel in ("models/data/biped.yaml", "models/data/tractor_trailer.yaml", "models/data/biped.urdf",
                "transport/interfaces/std_msgs/msg/Header.msg"):
        assert (site / rel).is_file(), rel

    # hybrid_team_msgs: the interface files and what rosidl generated from them
    msgs = install / "hybrid_team_msgs"
    want = sorted(p.name for p in (SRC / "hybrid_team_msgs/msg").glob("*.msg"))
    assert sorted(p.name for p in (msgs / "share/hybrid_team_msgs/msg").glob("*.msg")) == want
    for name in want:
        assert (msgs / "share/hybrid_team_msgs/msg" / name).read_text() == (SRC / "hybrid_team_msgs/msg" / name).read_text()
    assert (msgs / "share/ament_index/resource_index/packages/hybrid_team_msgs").is_file()
    assert (msgs / "share/ament_index/resource_index/rosidl_interfaces/hybrid_team_msgs").is_file()
    assert (msgs / "lib" / PYVER / "site-packages/hybrid_team_msgs/msg/__init__.py").is_file()
    assert list((msgs / "lib").glob("libhybrid_team_msgs__rosidl_typesupport_c.so"))


def test_colcon_install_runs_the_ros2_way(workspace, tmp_path):
    """`. install/local_setup.sh` on top of the ROS prefix (the venv), from outside the repository:
    every module imports from the install, the share data comes through the ament index, and the
    messages from the colcon-built hybrid_team_msgs."""
    install, _, _ = workspace
    modules = [m for pkg in PY_PACKAGES for m in source_modules(pkg)]
    env = clean_env(AMENT_PREFIX_PATH=VENV)                   # the underlay, as /opt/ros/jazzy
    setup = install / "local_setup.sh"
    rep = run_probe(tmp_path, modules, ["sh", "-c", f'. {shlex.quote(str(setup))} && exec "$@"', "sh"],
                    env, tmp_path, "msgs")
    assert rep["errors"] == {}
    for name, file in rep["modules"].items():
        pkg = name.split(".")[0]
        assert Path(file).is_relative_to(install / pkg / "lib" / PYVER / "site-packages"), (name, file)
    assert not any(Path(p).is_relative_to(SRC) for p in rep["sys_path"] if p), rep["sys_path"]
    share = install / "hybrid_team_control" / "share" / "hybrid_team_control"
    assert rep["source_roots"] == []
    assert Path(rep["share_dir"]) == share
    assert Path(rep["default_scenario"]) == share / "scenarios" / "paper.yaml"
    assert Path(rep["gains_dir"]) == share / "design" / "gains"
    assert Path(rep["msg_file"]) == install / "hybrid_team_msgs/share/hybrid_team_msgs/msg/AgentStateArray.msg"
    assert Path(rep["msgs_file"]).is_relative_to(install / "hybrid_team_msgs"), rep["msgs_file"]


def test_missing_subpackage_is_detected(workspace, tmp_path):
    """A copy of the install with models/ reduced to its data folder (what a models/ without
    __init__.py gave before, issue 13) fails both the file check and the import probe."""
    install, _, _ = workspace
    site = install / "hybrid_team_control" / "lib" / PYVER / "site-packages"
    broken = tmp_path / "site"
    shutil.copytree(site / "hybrid_team_control", broken / "hybrid_team_control")
    for f in (broken / "hybrid_team_control" / "models").glob("*.py"):
        f.unlink()
    assert (broken / "hybrid_team_control/models/data/biped.yaml").is_file()
    missing = missing_modules(broken, "hybrid_team_control")
    assert "hybrid_team_control.models" in missing and "hybrid_team_control.models.params" in missing
    assert "hybrid_team_control.runtime.scenario" not in missing
    # and it does not import (PYTHONPATH: the broken copy first; the editable install's finder
    # would otherwise fill the gap from the source tree, so it is switched off)
    guard = tmp_path / "guard"
    guard.mkdir()
    (guard / "sitecustomize.py").write_text(
        "import sys\nsys.meta_path[:] = [f for f in sys.meta_path if '__editable__' not in "
        "getattr(f, '__module__', '')]\n")
    proc = subprocess.run([sys.executable, "-c", "import hybrid_team_control.models.params as p; print(p.__file__)"],
                          cwd=tmp_path, env=clean_env(PYTHONPATH=f"{guard}{os.pathsep}{broken}"),
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode != 0 and "hybrid_team_control.models" in proc.stderr, proc.stdout + proc.stderr


def test_colcon_build_leaves_source_tree_clean(workspace):
    # ament_python runs `setup.py egg_info --egg-base <build-base>/<pkg>` and `build --build-base
    # <build-base>/<pkg>/build`; CMake builds out of tree: nothing lands in ros_ws/src
    _, leftovers, _ = workspace
    assert not leftovers, sorted(map(str, leftovers))


# ----------------------------------------------------------------------------- the Docker image
def _dockerfile_instructions() -> list:
    """(INSTRUCTION, argument text) of docker/Dockerfile, continuation lines joined."""
    out, cur = [], ""
    for raw in DOCKERFILE.read_text().splitlines():
        line = raw.strip()
        if not cur and (not line or line.startswith("#")):
            continue
        if cur and line.startswith("#"):
            continue
        cur += (" " if cur else "") + line.rstrip("\\").strip()
        if not line.endswith("\\"):
            word, _, rest = cur.partition(" ")
            out.append((word.upper(), rest))
            cur = ""
    return out


def test_dockerfile_builds_with_the_tested_script():
    """The image builds plainly with colcon through docker/build_workspace.sh -- the script
    `workspace` above runs -- and launches the paper scenario by default."""
    ins = _dockerfile_instructions()
    assert ins[0] == ("FROM", "ros:jazzy")
    runs = [arg for word, arg in ins if word == "RUN"]
    builds = [r for r in runs if "build_workspace.sh" in r]
    assert len(builds) == 1, runs
    assert "source /opt/ros/jazzy/setup.bash" in builds[0]
    m = re.search(r"PYTHON=(\S+)\s+(?:bash\s+)?\S*build_workspace\.sh\s+(\S+)\s+(\S+)\s+(\S+)", builds[0])
    assert m, builds[0]
    py, src, build, install = m.groups()
    assert py == "/opt/venv/bin/python" and src.endswith("ros_ws/src"), builds[0]
    assert not any(re.search(r"\bcolcon\b.*\bbuild\b", r) for r in runs if r not in builds), runs
    text = DOCKERFILE.read_text() + BUILD_SCRIPT.read_text()
    assert "--symlink-install" not in "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))
    # what the image copies is what the build and the install need (design/ for the gains)
    copies = " ".join(arg for word, arg in ins if word == "COPY")
    for path in ("ros_ws/src", "ros_ws/tools", "design", "docker/build_workspace.sh", "requirements.lock"):
        assert path in copies, (path, copies)
    # the overlay sourced at run time is the one the build wrote
    entry = [arg for word, arg in ins if word == "ENTRYPOINT"][0]
    assert f"{install}/local_setup.sh" in entry, (install, entry)
    cmd = json.loads([arg for word, arg in ins if word == "CMD"][0])
    assert cmd[:4] == ["ros2", "launch", "hybrid_team_sim", "paper_scenario.launch.py"], cmd


def _image_requirements() -> tuple:
    """(the lock's lines the Dockerfile installs, its exclusion pattern)."""
    runs = [arg for word, arg in _dockerfile_instructions() if word == "RUN"]
    pip = [r for r in runs if "requirements.lock" in r and "grep -v" in r]
    assert len(pip) == 1, runs
    m = re.search(r"grep -vE?x?\s+'([^']+)'", pip[0])
    assert m, pip[0]
    pattern = re.compile(m.group(1))
    lock = [ln.strip() for ln in (REPO / "requirements.lock").read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]
    return [ln for ln in lock if not pattern.search(ln)], m.group(1)


def test_docker_image_pins_the_pip_only_set():
    """The image's venv gets the lock minus what ros:jazzy's apt provides for its Python 3.12 (the
    ros-* wheels are cp311 builds of apt's packages): every runtime dependency without a usable
    rosdep key is in, pinned as in the lock."""
    req, pattern = _image_requirements()
    names = {re.split(r"[=<>!~ ]", ln, 1)[0].lower().replace("_", "-") for ln in req}
    assert not any(n.startswith("ros-") for n in names), sorted(names)
    for need in ("pin", "numba", "llvmlite", "cvxpy", "cvxopt", "cyclonedds", "mcap", "rosbags", "zstandard",
                 "lz4", "numpy", "scipy", "pyyaml", "matplotlib", "colcon-core", "colcon-ros", "colcon-cmake",
                 "catkin-pkg", "empy"):
        assert need in names, (need, pattern)
    assert all("==" in ln for ln in req), [ln for ln in req if "==" not in ln]


# ----------------------------------------------------------------------------- package.xml
# third-party top-level imports of the package sources -> the rosdep key package.xml must declare
ROSDEP_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
               "matplotlib": "python3-matplotlib", "numba": "python3-numba", "pinocchio": "pinocchio",
               "rclpy": "rclpy", "launch": "launch", "launch_ros": "launch_ros",
               "ament_index_python": "ament_index_python", "hybrid_team_msgs": "hybrid_team_msgs",
               "hybrid_team_control": "hybrid_team_control"}
# pip-only (no rosdep key on Ubuntu 24.04): package.xml names them in a comment
PIP_ONLY = {"cvxpy", "cvxopt", "cyclonedds", "mcap", "rosbags", "zstandard", "lz4", "foxglove_websocket"}


def _third_party_imports(pkg: str) -> set:
    names = set()
    root = SRC / pkg
    files = [f for f in root.rglob("*.py") if "__pycache__" not in f.parts and f.name != "setup.py"]
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != pkg and n != "__future__"}


@pytest.mark.parametrize("pkg", PY_PACKAGES)
def test_package_xml_declares_every_dependency(pkg):
    from catkin_pkg.package import parse_package
    xml = SRC / pkg / "package.xml"
    p = parse_package(str(xml))
    p.validate()
    assert p.get_build_type() == "ament_python"
    declared = {d.name for d in p.exec_depends}
    imports = _third_party_imports(pkg)
    unknown = imports - set(ROSDEP_KEYS) - PIP_ONLY
    assert not unknown, f"{pkg} imports {sorted(unknown)}: add its rosdep key to package.xml and here"
    for mod in imports - PIP_ONLY:
        assert ROSDEP_KEYS[mod] in declared, f"{xml}: <exec_depend>{ROSDEP_KEYS[mod]}</exec_depend> (imports {mod})"
    comments = " ".join(re.findall(r"<!--(.*?)-->", xml.read_text(), re.S))
    for mod in imports & PIP_ONLY:
        assert re.search(rf"\b{mod}\b", comments), f"{xml}: the pip-only {mod} is not named"
    # the ROS interfaces and run-time pieces every node uses, whether or not imported by name
    for key in ("rclpy", "rcl_interfaces", "rosgraph_msgs", "std_msgs", "builtin_interfaces", "hybrid_team_msgs",
                "ament_index_python", "python3-numpy", "python3-yaml", "python3-numba"):
        assert key in declared, (xml, key)
    if pkg == "hybrid_team_control":
        assert {"pinocchio", "python3-scipy", "geometry_msgs"} <= declared
    else:                                   # the system launch files are hybrid_team_sim's
        assert {"hybrid_team_control", "python3-matplotlib", "launch", "launch_ros"} <= declared


def test_msgs_package_xml_is_a_rosidl_package():
    from catkin_pkg.package import parse_package
    p = parse_package(str(SRC / "hybrid_team_msgs" / "package.xml"))
    p.validate()
    assert p.get_build_type() == "ament_cmake"
    assert {d.name for d in p.buildtool_depends} >= {"ament_cmake", "rosidl_default_generators"}
    assert "rosidl_default_runtime" in {d.name for d in p.exec_depends}
    assert "rosidl_interface_packages" in {g.name for g in p.member_of_groups}
    # every package a .msg file refers to is a dependency
    used = set()
    for f in (SRC / "hybrid_team_msgs" / "msg").glob("*.msg"):
        used |= set(re.findall(r"^\s*([a-z][a-z0-9_]*)/[A-Z]\w*", f.read_text(), re.M))
    assert used - {"hybrid_team_msgs"} <= {d.name for d in p.build_depends} & {d.name for d in p.exec_depends}


# ----------------------------------------------------------------------------- ./run's editable install
def test_editable_install_console_scripts():
    eps = importlib.metadata.entry_points(group="console_scripts")
    for name, (dist_name, target) in CONSOLE_SCRIPTS.items():
        matches = [ep for ep in eps if ep.name == name]
        assert [ep.value for ep in matches] == [target], (name, matches)
        dist = matches[0].dist
        assert dist is not None
        assert dist.name.replace("-", "_").lower() == dist_name
        # installed editable from this checkout (pip writes PEP 610 direct_url.json)
        direct_url = json.loads(dist.read_text("direct_url.json") or "{}")
        assert direct_url.get("dir_info", {}).get("editable") is True, direct_url
        assert direct_url["url"] == (SRC / dist_name).as_uri(), direct_url
