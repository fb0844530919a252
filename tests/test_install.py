"""The packages installed non-editable into a scratch prefix, and run from there (issue 13, part 5).

`pip install --no-deps --no-build-isolation --prefix <scratch>` of hybrid_team_control and
hybrid_team_sim -- what `pip install .` users get; the colcon install is tests/test_packaging.py's --
built from a copy of the checkout's layout (ros_ws/src/<pkg> + design/: pip builds in the source
folder, which must stay clean), the copy deleted right after the install. `--ignore-installed` keeps
pip from uninstalling the venv's editable install of the same names (it would, with --prefix alone).

Every run below uses only the scratch prefix: PYTHONPATH names its site-packages and a guard folder,
whose sitecustomize.py (inherited by every node process the launcher starts)
- removes the editable install's finders, so the checkout's source tree cannot fill a gap;
- logs (an audit hook on open / listdir / scandir) every file of the repository that any process
  reads, the venv (sys.prefix: the interpreter, the ROS 2 wheels, hybrid_team_msgs) excepted;
and runs start in a folder outside the repository. Each test asserts the log stayed empty.

Checked: the share layout (the gains byte-identical to the repository's), that the install does
not refer back to the repository or to the sources it was built from, that every module of both
packages imports from the install and finds the installed data, and two launched runs from there,
read back with rosbags: the installed paper scenario (its relative `design/gains` resolved to the
installed share) on the native DDS backend, and a copy of tests/data/scenario_small.yaml, also with
its relative gains folder, on the rclpy backend. Also here, in-process: how a relative gains folder
resolves from the checkout, the error that names every place searched, and the ament-index lookup.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from conftest import fresh_domain_id
from test_packaging import GAINS, PY_PACKAGES, clean_env, missing_modules, run_probe, source_modules

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros_ws" / "src"
VENV = Path(sys.prefix)
PYVER = f"python{sys.version_info.major}.{sys.version_info.minor}"
SMALL = REPO / "tests" / "data" / "scenario_small.yaml"

GUARD = r'''
"""Test guard (tests/test_install.py): the run may not use the repository's source tree."""
import os
import sys

_REPO = os.environ["HYBRID_TEAM_GUARD_REPO"]
_ALLOW = [p for p in os.environ.get("HYBRID_TEAM_GUARD_ALLOW", "").split(os.pathsep) if p]
_LOG = os.environ["HYBRID_TEAM_GUARD_LOG"]
_EVENTS = frozenset(("open", "os.listdir", "os.scandir"))


def _inside(path):
    p = os.path.abspath(path)
    if not (p == _REPO or p.startswith(_REPO + os.sep)):
        return False
    return not any(p == a or p.startswith(a + os.sep) for a in _ALLOW)


def _hook(event, args):
    if event not in _EVENTS or not args:
        return
    path = args[0]
    if not isinstance(path, (str, bytes, os.PathLike)):
        return
    try:
        path = os.fsdecode(path)
    except (TypeError, ValueError):
        return
    if path and _inside(path):
        with open(_LOG, "a") as log:
            log.write(f"{os.getpid()} {event} {path} argv={sys.argv[:3]}\n")


# the editable install of ./run: its finders (on sys.meta_path, sys.path_hooks, a sys.path marker)
sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in getattr(f, "__module__", "")]
sys.path_hooks[:] = [h for h in sys.path_hooks if "__editable__" not in getattr(h, "__module__", "")]
sys.path[:] = [p for p in sys.path if "__editable__" not in p and not (p and _inside(p))]
sys.path_importer_cache.clear()
sys.addaudithook(_hook)

# chain to the sitecustomize this one shadows, if there is one
import importlib.machinery as _m  # noqa: E402
_here = os.path.dirname(os.path.abspath(__file__))
_spec = _m.PathFinder.find_spec("sitecustomize", [p for p in sys.path if os.path.abspath(p or ".") != _here])
if _spec is not None and _spec.loader is not None:
    import importlib.util as _u  # noqa: E402
    _spec.loader.exec_module(_u.module_from_spec(_spec))
'''


@dataclass
class Install:
    prefix: Path
    site: Path
    share: Path
    bin: Path
    guard: Path
    log: Path
    base: Path
    built_from: Path


def _venv_state() -> dict:
    """The venv's own (editable) installs of our packages: must be untouched by the test."""
    site = VENV / "lib" / PYVER / "site-packages"
    out = {}
    for pkg in PY_PACKAGES:
        for info in sorted(site.glob(f"{pkg}-*.dist-info")):
            out[info.name] = {f.name: f.read_bytes() for f in info.iterdir() if f.is_file()}
        out[pkg + ".pth"] = sorted(p.name for p in site.glob(f"__editable__*{pkg}*"))
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("install")
    assert REPO not in base.parents and base != REPO
    checkout = base / "checkout"
    skip = shutil.ignore_patterns("__pycache__", "build", "*.egg-info", "*.nbi", "*.nbc", "*.pyc")
    for pkg in PY_PACKAGES:
        shutil.copytree(SRC / pkg, checkout / "ros_ws" / "src" / pkg, ignore=skip)
    shutil.copytree(REPO / "design", checkout / "design", ignore=skip)
    prefix = base / "prefix"
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-cache-dir",
           "--ignore-installed", "--no-warn-script-location", "--disable-pip-version-check", "--no-input",
           "--prefix", str(prefix), *(str(checkout / "ros_ws" / "src" / pkg) for pkg in PY_PACKAGES)]
    before = _venv_state()
    proc = subprocess.run(cmd, cwd=base, env=clean_env(PIP_CONFIG_FILE=os.devnull, PYTHONDONTWRITEBYTECODE="1"),
                          capture_output=True, text=True, timeout=600, check=False)
    assert _venv_state() == before, (
        "pip changed the venv's editable install; restore it with: .venv/bin/python -m pip install "
        "--no-deps --no-build-isolation -e ros_ws/src/hybrid_team_control -e ros_ws/src/hybrid_team_sim")
    assert proc.returncode == 0, f"$ {' '.join(cmd)}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    shutil.rmtree(checkout)                     # nothing may need the sources it was built from
    guard = base / "guard"
    guard.mkdir()
    (guard / "sitecustomize.py").write_text(GUARD)
    (base / "run").mkdir()
    return Install(prefix, prefix / "lib" / PYVER / "site-packages", prefix / "share", prefix / "bin",
                   guard, base / "guard.log", base, checkout)


def _env(inst: Install, **extra) -> dict:
    """Only the scratch install on PYTHONPATH, behind the guard; a fresh DDS domain, localhost."""
    env = clean_env(**{
        "PYTHONPATH": os.pathsep.join([str(inst.guard), str(inst.site)]),
        "HYBRID_TEAM_GUARD_REPO": REPO, "HYBRID_TEAM_GUARD_ALLOW": VENV, "HYBRID_TEAM_GUARD_LOG": inst.log,
        "ROS_DOMAIN_ID": fresh_domain_id(), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", **extra})
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def _guard_log(inst: Install) -> list:
    return inst.log.read_text().splitlines() if inst.log.exists() else []


def test_installed_layout_refers_nowhere_back(installed):
    share = installed.share / "hybrid_team_control"
    for rel in ("package.xml", "scenarios/paper.yaml", "urdf/biped.urdf", "design/paper.yaml"):
        assert (share / rel).is_file(), rel
    for rel in ("package.xml", "launch/paper_scenario.launch.py", "launch/scenario.launch.py"):
        assert (installed.share / "hybrid_team_sim" / rel).is_file(), rel
    for name in GAINS:
        assert (share / "design/gains" / name).read_bytes() == (REPO / "design/gains" / name).read_bytes(), name
    for pkg in PY_PACKAGES:
        assert (installed.share / "ament_index/resource_index/packages" / pkg).is_file()
        assert (installed.share / pkg / "package.xml").is_file()
        assert missing_modules(installed.site, pkg) == []
    for exe in ("hybrid-team", "agent_controller", "leader_reference", "plant_simulator", "recorder", "replay"):
        assert os.access(installed.bin / exe, os.X_OK), exe
    # a plain install: no editable hooks, no links into a source tree
    assert not list(installed.site.glob("__editable__*")) and not list(installed.site.glob("*.egg-link"))
    assert not list(installed.site.glob("*.pth"))
    for direct_url in installed.site.glob("*.dist-info/direct_url.json"):
        assert json.loads(direct_url.read_text()).get("dir_info", {}).get("editable") is not True
    # no file names the repository (other than the venv's interpreter in the script shebangs) nor
    # the deleted build copy (other than pip's informational direct_url.json)
    repo, venv, copy = str(REPO).encode(), str(VENV).encode(), str(installed.built_from).encode()
    for f in installed.prefix.rglob("*"):
        if not f.is_file() or f.suffix == ".npz" or f.stat().st_size > 4_000_000:
            continue
        data = f.read_bytes()
        i = data.find(repo)
        while i >= 0:
            assert data[i:i + len(venv)] == venv, (f, data[max(0, i - 40):i + 80])
            i = data.find(repo, i + 1)
        if f.name != "direct_url.json":
            assert copy not in data, f


def test_guard_sees_the_repository_and_hides_the_source_tree(installed):
    """The guard is not vacuous: it logs a read of a repository file, and with it the editable
    finder is gone (so a package missing from the install would fail to import)."""
    log = installed.base / "guard_selftest.log"
    code = ("import sys, hybrid_team_control as h; "
            f"open({str(REPO / 'README.md')!r}).read(); "
            "print(h.__file__); print(any('_EditableFinder' in repr(f) for f in sys.meta_path))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=installed.base / "run",
                          env=_env(installed, HYBRID_TEAM_GUARD_LOG=log), capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    file, editable = proc.stdout.split()
    assert Path(file).is_relative_to(installed.site) and editable == "False", proc.stdout
    assert str(REPO / "README.md") in log.read_text()


def test_every_module_imports_from_the_install(installed):
    modules = [m for pkg in PY_PACKAGES for m in source_modules(pkg)]
    assert "hybrid_team_control.models.params" in modules and "hybrid_team_sim.recording.bag" in modules
    rep = run_probe(installed.base, modules, [], _env(installed), installed.base / "run")
    assert rep["errors"] == {}
    assert sorted(rep["modules"]) == sorted(modules)
    for name, file in rep["modules"].items():
        assert Path(file).is_relative_to(installed.site), (name, file)
    assert not any(p and Path(p).is_relative_to(SRC) for p in rep["sys_path"]), rep["sys_path"]
    share = installed.share / "hybrid_team_control"
    assert rep["source_roots"] == []
    assert Path(rep["share_dir"]) == share
    assert Path(rep["default_scenario"]) == share / "scenarios/paper.yaml"
    assert Path(rep["gains_dir"]) == share / "design/gains"          # paper.yaml: gains {dir: design/gains}
    # the native backend's types come from the installed hybrid_team_msgs (the venv is its prefix)
    assert Path(rep["msg_file"]) == VENV / "share/hybrid_team_msgs/msg/AgentStateArray.msg"
    assert _guard_log(installed) == []


def _launch(installed, scenario: Path, bag: Path, backend: str, duration: float = 2.0):
    cmd = [str(installed.bin / "hybrid-team"), "launch", str(scenario), "--duration", str(duration),
           "--record", str(bag), "--backend", backend]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=installed.base / "run", env=_env(installed), capture_output=True, text=True,
                          timeout=900, check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"$ {' '.join(cmd)}\n{out[-6000:]}"
    assert f"backend {backend}" in out and "died none" in out and "misses 0" in out, out[-3000:]
    return out, time.monotonic() - t0


def _read_bag(bag: Path) -> tuple:
    """({per-agent topic: message count}, {topic: type}, first team1/leader state, the recorded
    scenario). A per-team array (processes.topics: per_team) counts for each element's per-agent
    topic, `/<agent_id>/state` or `/<agent_id>/command`."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    counts, first = {}, None
    leaf = {"states": ("states", "state"), "commands": ("commands", "command")}
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            kind = conn.topic.rsplit("/", 1)[-1]
            if conn.msgtype.endswith("Array") and kind in leaf:
                field, per_agent = leaf[kind]
                for el in getattr(reader.deserialize(raw, conn.msgtype), field):
                    key = f"/{el.agent_id}/{per_agent}"
                    counts[key] = counts.get(key, 0) + 1
                    types.setdefault(key, conn.msgtype[:-len("Array")])
                    if first is None and key == "/team1/leader/state":
                        first = el
            elif first is None and conn.topic == "/team1/leader/state":
                first = reader.deserialize(raw, conn.msgtype)
    with open(bag, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return counts, types, first, yaml.safe_load(meta["hybrid_team"]["scenario_yaml"])


def _check_run(bag: Path, agents: list, steps: int, gains_dir: Path):
    counts, types, first, scenario = _read_bag(bag)
    assert types["/clock"] == "rosgraph_msgs/msg/Clock"
    assert steps - 2 <= counts["/clock"] <= steps + 2, counts["/clock"]
    for agent in agents:
        assert types[f"/{agent}/state"] == "hybrid_team_msgs/msg/AgentState"
        assert steps - 2 <= counts[f"/{agent}/state"] <= steps + 2, (agent, counts[f"/{agent}/state"])
        assert counts[f"/{agent}/command"] >= steps - 2, (agent, counts[f"/{agent}/command"])
    assert first is not None and first.agent_id == "team1/leader" and len(first.state) == 6
    assert Path(scenario["gains"]["dir"]) == gains_dir, scenario["gains"]
    return counts


@pytest.mark.slow
def test_installed_paper_scenario_runs_on_dds(installed):
    """The installed paper.yaml, run from the install: its relative gains folder resolves to the
    installed share; every agent of the 3 teams steps 2 s (200 steps); nothing read from the repo."""
    share = installed.share / "hybrid_team_control"
    bag = installed.base / "run" / "paper_dds.mcap"
    out, wall = _launch(installed, share / "scenarios" / "paper.yaml", bag, "dds")
    assert "launch: done: 200 steps" in out, out[-2000:]
    agents = [f"team{i}/leader" for i in (1, 2, 3)] + [f"team{i}/follower{j}" for i in (1, 2, 3) for j in range(1, 7)]
    _check_run(bag, agents, 200, share / "design" / "gains")
    assert _guard_log(installed) == []
    print(f"installed paper scenario, dds: {wall:.1f} s wall")


@pytest.mark.slow
def test_copied_small_scenario_runs_on_rclpy(installed):
    """tests/data/scenario_small.yaml copied to a folder without design/ (relative gains folder
    unchanged), launched on rclpy from the install: the gains resolve to the installed share."""
    d = installed.base / "run" / "small"
    d.mkdir()
    scenario = d / "scenario.yaml"
    shutil.copy(SMALL, scenario)
    assert yaml.safe_load(scenario.read_text())["gains"]["dir"] == "design/gains"
    bag = d / "small_rclpy.mcap"
    out, wall = _launch(installed, scenario, bag, "rclpy")
    assert "launch: done: 200 steps" in out, out[-2000:]
    agents = [f"team{i}/{a}" for i in (1, 2) for a in ("leader", "follower1", "follower2")]
    _check_run(bag, agents, 200, installed.share / "hybrid_team_control" / "design" / "gains")
    assert _guard_log(installed) == []
    print(f"copied small scenario, rclpy: {wall:.1f} s wall")


# ----------------------------------------------------------------------------- resolution, in-process
def _small_copy(tmp_path, **changes) -> Path:
    cfg = yaml.safe_load(SMALL.read_text())
    for key, value in changes.items():
        cfg[key].update(value)
    p = tmp_path / "scn" / "s.yaml"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def test_relative_gains_resolve_against_the_checkout_from_anywhere(tmp_path, monkeypatch):
    """Running from the checkout (editable install), a scenario outside the repository, started
    from a folder outside it, still finds `design/gains` (the source tree's data roots)."""
    from hybrid_team_control import resources
    from hybrid_team_control.runtime.scenario import load_scenario
    monkeypatch.chdir(tmp_path)
    assert resources.source_roots()[0] == SRC / "hybrid_team_control" and REPO in resources.source_roots()
    sc = load_scenario(_small_copy(tmp_path))
    assert sc.gains_dir == REPO / "design" / "gains"
    # the scenario's own folder comes first
    (tmp_path / "scn" / "design" / "gains").mkdir(parents=True)
    sc = load_scenario(_small_copy(tmp_path), check_gain_files=False)
    assert sc.gains_dir == tmp_path / "scn" / "design" / "gains"


def test_missing_gains_folder_names_every_place_searched(tmp_path, monkeypatch):
    from hybrid_team_control.runtime.scenario import ScenarioError, load_scenario
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    p = _small_copy(tmp_path, gains={"dir": "nowhere/gains"})
    with pytest.raises(ScenarioError) as err:
        load_scenario(p, check_gain_files=False)
    msg = str(err.value)
    assert msg.startswith(f"{p}: gains.dir: nowhere/gains not found; searched "), msg
    for place in (tmp_path / "scn", work, REPO):
        assert str(place / "nowhere" / "gains") in msg, (place, msg)


def _fake_prefix(root: Path, pkg: str = "hybrid_team_control") -> Path:
    (root / "share/ament_index/resource_index/packages").mkdir(parents=True)
    (root / "share/ament_index/resource_index/packages" / pkg).write_text("")
    (root / "share" / pkg).mkdir(parents=True)
    (root / "share" / pkg / "package.xml").write_text("<package/>")
    return root / "share" / pkg


@pytest.mark.parametrize("with_ament_index_python", [True, False])
def test_share_dir_through_the_ament_index(tmp_path, monkeypatch, with_ament_index_python):
    from hybrid_team_control import resources
    if not with_ament_index_python:             # the marker is then read directly
        monkeypatch.setitem(sys.modules, "ament_index_python", None)
        monkeypatch.setitem(sys.modules, "ament_index_python.packages", None)
    empty = tmp_path / "empty"
    (empty / "share").mkdir(parents=True)
    share = _fake_prefix(tmp_path / "overlay")
    monkeypatch.setenv("AMENT_PREFIX_PATH", os.pathsep.join([str(empty), str(tmp_path / "overlay")]))
    assert resources.share_dirs()[0] == share
    assert resources.share_dir() == share
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(empty))
    assert share not in resources.share_dirs()


def test_install_prefix_of_a_package_folder():
    from hybrid_team_control.resources import install_prefix
    assert install_prefix(Path("/opt/x/lib/python3.12/site-packages/hybrid_team_control")) == Path("/opt/x")
    assert install_prefix(Path("/usr/lib/python3/dist-packages/hybrid_team_control")) == Path("/usr")
    assert install_prefix(Path("/ws/install/p/lib64/python3.11/site-packages/p")) == Path("/ws/install/p")
    assert install_prefix(SRC / "hybrid_team_control" / "hybrid_team_control") is None


def test_msg_search_covers_the_installed_msgs(tmp_path, monkeypatch):
    """An ament prefix's share/ first; the venv's (sys.prefix) share/ where ./run installed
    hybrid_team_msgs; the bundled copies last."""
    from hybrid_team_control.transport import msg_defs
    d = tmp_path / "pfx" / "share" / "hybrid_team_msgs" / "msg"
    d.mkdir(parents=True)
    (d / "AgentState.msg").write_text((SRC / "hybrid_team_msgs/msg/AgentState.msg").read_text())
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "pfx"))
    roots = msg_defs.search_roots()
    assert roots[0] == tmp_path / "pfx" / "share"
    assert VENV / "share" in roots and roots[-1].name == "interfaces"
    assert msg_defs.find_msg_file("hybrid_team_msgs/msg/AgentState") == d / "AgentState.msg"


def test_default_scenario_from_the_checkout():
    from hybrid_team_sim.demo import default_scenario
    assert default_scenario() == SRC / "hybrid_team_control" / "scenarios" / "paper.yaml"
