"""Robot descriptions of issue 17 item 1: the tractor-trailer and biped URDFs.

Both load in Pinocchio with the parameter files' total masses (Table 1: 1.41 kg, Table 2: 23.713
kg) and the right joints; the tractor-trailer's frames follow the model's state convention
(base_link at P0 heading phi_0, trailer_link at P1 heading phi_1, hitch angle phi_1 - phi_0, P0 = P1
+ d e_1); every link hangs on one joint; and both files are installed with the package and found
through its data lookups (`models.params.DATA`, `resources.find_data("urdf/...")`).
"""
import json
import math
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from hybrid_team_control.models.params import DATA, load_biped, load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros_ws" / "src" / "hybrid_team_control"
URDFS = ("biped.urdf", "tractor_trailer.urdf")
# Masses are written with every digit of the parameter files (Table 1 / Table 2 have at most 4
# significant digits, the URDF writes 6): the sums differ only by float rounding, ~1e-15 kg.
MASS_TOL = 1e-9
WHEEL_DISK_IZZ = 4.9375e-06      # m (3 r^2 + w^2) / 12 of one wheel: what the planar model neglects


def urdf_path(name: str) -> Path:
    return Path(str(DATA / name))


def tt_model():
    """The tractor-trailer on a planar root joint (x, y, yaw of base_link)."""
    return pin.buildModelFromUrdf(str(urdf_path("tractor_trailer.urdf")), pin.JointModelPlanar())


def moving_joints(root) -> list:
    return [j.get("name") for j in root.iter("joint") if j.get("type") != "fixed"]


@pytest.mark.parametrize("name", URDFS)
def test_every_link_hangs_on_one_joint_and_every_joint_names_known_links(name):
    root = ET.parse(urdf_path(name)).getroot()
    links = [link.get("name") for link in root.findall("link")]
    assert len(links) == len(set(links)), "duplicate link names"
    parents = [j.find("parent").get("link") for j in root.findall("joint")]
    children = [j.find("child").get("link") for j in root.findall("joint")]
    assert set(parents) | set(children) <= set(links), set(parents) | set(children) - set(links)
    assert len(children) == len(set(children)), "a link is the child of two joints"
    roots = set(links) - set(children)
    assert roots == {"torso" if name == "biped.urdf" else "base_link"}, roots
    assert set(links) == roots | set(children)        # no link outside the tree


def test_biped_loads_with_table2_mass_and_12_actuated_joints():
    model = pin.buildModelFromUrdf(str(urdf_path("biped.urdf")), pin.JointModelFreeFlyer())
    assert pin.computeTotalMass(model) == pytest.approx(load_biped().masses.sum(), abs=MASS_TOL)
    assert pin.computeTotalMass(model) == pytest.approx(23.713, abs=MASS_TOL)
    assert model.njoints - 2 == 12 and model.nv == 6 + 12            # universe, free flyer, 12 joints
    root = ET.parse(urdf_path("biped.urdf")).getroot()
    assert len(moving_joints(root)) == 12
    assert {j.get("type") for j in root.iter("joint") if j.get("type") != "fixed"} == {"revolute"}


def test_tractor_trailer_loads_with_table1_mass_and_its_three_joints():
    p = load_tractor_trailer()
    model = tt_model()
    total = p.m_t0 + p.m_t1 + 2 * p.m_w
    assert total == pytest.approx(1.41, abs=1e-12)
    assert pin.computeTotalMass(model) == pytest.approx(total, abs=MASS_TOL)
    assert sorted(model.names[i] for i in range(2, model.njoints)) == \
        ["hitch_joint", "left_wheel_joint", "right_wheel_joint"]
    assert model.nv == 3 + 3                                          # planar root + 2 wheels + hitch
    root = ET.parse(urdf_path("tractor_trailer.urdf")).getroot()
    kinds = {j.get("name"): j.get("type") for j in root.iter("joint")}
    assert kinds == {"left_wheel_joint": "continuous", "right_wheel_joint": "continuous",
                     "hitch_joint": "continuous", "trailer_joint": "fixed"}


def test_tractor_trailer_bodies_carry_table1_masses_inertias_and_offsets():
    p = load_tractor_trailer()
    model = tt_model()
    body = {model.names[i]: model.inertias[i] for i in range(1, model.njoints)}
    tractor, trailer = body["root_joint"], body["hitch_joint"]          # base_link; drawbar + trailer
    assert tractor.mass == pytest.approx(p.m_t0, abs=MASS_TOL)
    assert tractor.lever[:2] == pytest.approx([p.l_0, 0.0])             # P0c = P0 + l_0 e_0
    assert tractor.inertia[2, 2] == pytest.approx(p.I_phi0, rel=1e-12)
    assert trailer.mass == pytest.approx(p.m_t1, abs=MASS_TOL)
    assert trailer.lever[:2] == pytest.approx([-p.d + p.l_1, 0.0])      # P1c = P1 + l_1 e_1, P1 = P0 - d e_1
    assert trailer.inertia[2, 2] == pytest.approx(p.I_phi1, rel=1e-12)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        jid = model.getJointId(f"{side}_wheel_joint")
        assert body[f"{side}_wheel_joint"].mass == pytest.approx(p.m_w, abs=MASS_TOL)
        assert model.jointPlacements[jid].translation == pytest.approx([0.0, sign * p.b, p.r])
    # the yaw inertia of the tractor group about P0 is the model's Mbar_22 (11), plus the wheel
    # disks' own yaw inertia, which the planar model leaves out (0.16 % of it)
    yaw = tractor.inertia[2, 2] + tractor.mass * p.l_0 ** 2
    yaw += sum(body[f"{s}_wheel_joint"].inertia[2, 2] + p.m_w * p.b ** 2 for s in ("left", "right"))
    assert yaw == pytest.approx(TractorTrailer(p).m_w0 + 2 * WHEEL_DISK_IZZ, rel=1e-9)
    for inertia in body.values():                                       # physical: triangle inequality
        ev = np.linalg.eigvalsh(inertia.inertia)
        assert ev.min() > 0 and 2 * ev.max() <= ev.sum() * (1 + 1e-9)


def test_hitch_offset_is_the_hitch_length_and_frames_follow_the_state():
    """With base_link at (P0, phi_0) and hitch_joint = phi_1 - phi_0, trailer_link sits at the
    state's (x_t1, y_t1, phi_1): P0 = P1 + d e_1 of models/tractor_trailer.py."""
    p = load_tractor_trailer()
    root = ET.parse(urdf_path("tractor_trailer.urdf")).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    xyz = [float(v) for v in joints["trailer_joint"].find("origin").get("xyz").split()]
    assert xyz == pytest.approx([-p.d, 0.0, 0.0])
    assert [float(v) for v in joints["hitch_joint"].find("axis").get("xyz").split()] == [0.0, 0.0, 1.0]
    model = tt_model()
    data = model.createData()
    trailer, base = model.getFrameId("trailer_link"), model.getFrameId("base_link")
    rng = np.random.default_rng(17)
    for _ in range(10):
        x1, y1, f1 = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-np.pi, np.pi)
        f0 = f1 + rng.uniform(-1.2, 1.2)                              # articulation delta = f0 - f1
        p0 = np.array([x1, y1]) + p.d * np.array([math.cos(f1), math.sin(f1)])
        q = np.r_[p0, math.cos(f0), math.sin(f0), 1.0, 0.0, 1.0, 0.0, 1.0, 0.0]
        hitch = model.idx_qs[model.getJointId("hitch_joint")]
        q[hitch:hitch + 2] = math.cos(f1 - f0), math.sin(f1 - f0)
        pin.framesForwardKinematics(model, data, q)
        T_tr, T_b = data.oMf[trailer], data.oMf[base]
        assert T_tr.translation == pytest.approx([x1, y1, 0.0], abs=1e-12)
        assert math.atan2(T_tr.rotation[1, 0], T_tr.rotation[0, 0]) == pytest.approx(math.atan2(
            math.sin(f1), math.cos(f1)), abs=1e-12)
        assert np.linalg.norm(T_b.translation - T_tr.translation) == pytest.approx(p.d, abs=1e-12)


# ----------------------------------------------------------------------------- installed
PROBE = r'''
import json, sys
import hybrid_team_control
from hybrid_team_control import resources
from hybrid_team_control.models.params import DATA
out = {"package": hybrid_team_control.__file__, "source_roots": [str(p) for p in resources.source_roots()]}
for name in sys.argv[1:]:
    out[name] = {"share": str(resources.find_data("urdf/" + name)), "data": str(DATA / name),
                 "data_is_file": (DATA / name).is_file()}
print("PROBE " + json.dumps(out))
'''


@pytest.mark.slow
def test_installed_package_ships_both_urdfs_found_by_the_package_lookups(tmp_path):
    """A plain `pip install --prefix` of a copy of the package (setup.py's package_data and
    data_files globs): both URDFs come out under share/hybrid_team_control/urdf/ and in the
    package data, and the installed package finds them there with its own lookups."""
    src = tmp_path / "src"
    shutil.copytree(SRC, src, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info",
                                                            "*.nbi", "*.nbc", "*.pyc"))
    prefix = tmp_path / "prefix"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}
    env.update(HYBRID_TEAM_DESIGN_DIR=str(REPO / "design"), PIP_CONFIG_FILE=os.devnull,
               PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-cache-dir",
           "--ignore-installed", "--no-compile", "--no-warn-script-location", "--disable-pip-version-check",
           "--no-input", "--prefix", str(prefix), str(src)]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    site = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    (tmp_path / "probe.py").write_text(PROBE)
    env["PYTHONPATH"] = str(site)
    run = subprocess.run([sys.executable, str(tmp_path / "probe.py"), *URDFS], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120, check=False)
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith("PROBE ")]
    assert run.returncode == 0 and lines, run.stdout[-2000:] + run.stderr[-2000:]
    rep = json.loads(lines[-1][len("PROBE "):])
    assert Path(rep["package"]).is_relative_to(site) and rep["source_roots"] == []
    for name in URDFS:
        shipped = urdf_path(name).read_bytes()
        share = Path(rep[name]["share"])
        assert share == (prefix / "share" / "hybrid_team_control" / "urdf" / name).resolve()
        assert share.read_bytes() == shipped
        assert rep[name]["data_is_file"] and Path(rep[name]["data"]).is_relative_to(site)
        assert Path(rep[name]["data"]).read_bytes() == shipped
