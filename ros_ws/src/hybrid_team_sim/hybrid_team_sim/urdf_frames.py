"""URDF kinematics for the visualizer (issue 17): the joints of a robot description, the transform
each joint puts between its parent and child link at a joint position (what robot_state_publisher
broadcasts on /tf), forward kinematics to the root, and the description's text with every link
name prefixed (robot_state_publisher's `frame_prefix`, written into the text so that any viewer
finds the frames of several robots in one TF tree).

Quaternions are (x, y, z, w). A joint's transform is its origin (xyz, rpy: R = Rz(yaw) Ry(pitch)
Rx(roll), URDF's fixed-axis convention) followed by the rotation about its axis by the position
(revolute, continuous) or the translation along it (prismatic); fixed joints have the origin only.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources

IDENTITY = (0.0, 0.0, 0.0, 1.0)
MOVABLE = ("revolute", "continuous", "prismatic")
SUPPORTED = MOVABLE + ("fixed",)


def quat_mul(a: tuple, b: tuple) -> tuple:
    """Hamilton product a * b."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def axis_quat(axis: tuple, angle: float) -> tuple:
    """Rotation by `angle` about the unit vector `axis`."""
    s = math.sin(0.5 * angle)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle))


def yaw_quat(yaw: float) -> tuple:
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def rpy_quat(roll: float, pitch: float, yaw: float) -> tuple:
    """URDF rpy: Rz(yaw) Ry(pitch) Rx(roll)."""
    return quat_mul(quat_mul(axis_quat((0.0, 0.0, 1.0), yaw), axis_quat((0.0, 1.0, 0.0), pitch)),
                    axis_quat((1.0, 0.0, 0.0), roll))


def rotate(q: tuple, v: tuple) -> tuple:
    """q v q^-1 for a unit quaternion q."""
    x, y, z, _ = quat_mul(quat_mul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def compose(a: tuple, b: tuple) -> tuple:
    """(xyz, quat) of frame b expressed through frame a: a * b."""
    (ta, qa), (tb, qb) = a, b
    r = rotate(qa, tb)
    return ((ta[0] + r[0], ta[1] + r[1], ta[2] + r[2]), quat_mul(qa, qb))


@dataclass(frozen=True)
class Joint:
    name: str
    type: str
    parent: str
    child: str
    xyz: tuple
    quat: tuple                 # of the origin's rpy
    axis: tuple                 # unit vector

    @property
    def movable(self) -> bool:
        return self.type in MOVABLE

    def transform(self, position: float = 0.0) -> tuple:
        """(xyz, quat) of the child link in the parent link at `position` [rad or m]."""
        if self.type == "fixed":
            return self.xyz, self.quat
        if self.type == "prismatic":
            d = rotate(self.quat, tuple(a * position for a in self.axis))
            return (self.xyz[0] + d[0], self.xyz[1] + d[1], self.xyz[2] + d[2]), self.quat
        q = axis_quat(self.axis, position)
        return self.xyz, (q if self.quat == IDENTITY else quat_mul(self.quat, q))


def _floats(text: str | None, n: int, default: float, where: str) -> tuple:
    if text is None:
        return (default,) * n
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        values = ()
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{where}: expected {n} finite numbers, got {text!r}")
    return values


def _joint(el, where: str) -> Joint:
    name, kind = el.get("name"), el.get("type")
    if not name or kind not in SUPPORTED:
        raise ValueError(f"{where}: joint {name!r}: type {kind!r} is not one of {', '.join(SUPPORTED)}")
    parent, child = el.find("parent"), el.find("child")
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        raise ValueError(f"{where}: joint {name}: needs <parent link=...> and <child link=...>")
    origin = el.find("origin")
    xyz = _floats(None if origin is None else origin.get("xyz"), 3, 0.0, f"{where}: joint {name} origin xyz")
    rpy = _floats(None if origin is None else origin.get("rpy"), 3, 0.0, f"{where}: joint {name} origin rpy")
    axis_el = el.find("axis")
    axis = _floats(None if axis_el is None else axis_el.get("xyz"), 3, 0.0, f"{where}: joint {name} axis")
    if axis_el is None:
        axis = (1.0, 0.0, 0.0)                        # URDF's default axis
    norm = math.sqrt(sum(a * a for a in axis))
    if kind in MOVABLE and norm == 0.0:
        raise ValueError(f"{where}: joint {name}: zero axis")
    axis = tuple(a / norm for a in axis) if norm else axis
    quat = IDENTITY if rpy == (0.0, 0.0, 0.0) else rpy_quat(*rpy)
    return Joint(name, kind, parent.get("link"), child.get("link"), xyz, quat, axis)


class RobotTree:
    """The links and joints of a URDF (a tree: one root, each link the child of at most one joint)."""

    def __init__(self, text: str, where: str = "URDF"):
        try:
            self._root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ValueError(f"{where}: not valid XML ({exc})") from None
        if self._root.tag != "robot":
            raise ValueError(f"{where}: expected a <robot> element, got <{self._root.tag}>")
        self.where = where
        self.links = [el.get("name") for el in self._root.findall("link")]
        self.joints = [_joint(el, where) for el in self._root.findall("joint")]
        children = [j.child for j in self.joints]
        unknown = sorted(({j.parent for j in self.joints} | set(children)) - set(self.links))
        if unknown or len(set(children)) != len(children):
            raise ValueError(f"{where}: not a tree (links {unknown} undefined, or a link with two parents)")
        roots = [name for name in self.links if name not in children]
        if len(roots) != 1:
            raise ValueError(f"{where}: expected one root link, found {roots}")
        self.root = roots[0]
        self.by_child = {j.child: j for j in self.joints}

    @classmethod
    def packaged(cls, name: str) -> "RobotTree":
        """A URDF shipped with hybrid_team_control (models/data/<name>)."""
        path = resources.files("hybrid_team_control.models") / "data" / name
        try:
            text = path.read_text()
        except OSError as exc:
            raise ValueError(f"robot description {name}: cannot read {path} ({exc})") from None
        return cls(text, str(path))

    @property
    def movable(self) -> list:
        return [j for j in self.joints if j.movable]

    def link_pose(self, link: str, positions: dict | None = None) -> tuple:
        """(xyz, quat) of `link` in the root link, joint positions by name (missing: 0)."""
        positions = positions or {}
        pose = ((0.0, 0.0, 0.0), IDENTITY)
        chain = []
        while link != self.root:
            j = self.by_child[link]
            chain.append(j)
            link = j.parent
        for j in reversed(chain):
            pose = compose(pose, j.transform(positions.get(j.name, 0.0)))
        return pose

    def with_root(self, link: str, joint: str, xyz: tuple) -> "RobotTree":
        """A copy with a new root `link` holding the old root through the fixed `joint` at `xyz`."""
        root = ET.fromstring(ET.tostring(self._root))
        root.insert(0, ET.Element("link", name=link))
        j = ET.Element("joint", name=joint, type="fixed")
        ET.SubElement(j, "parent", link=link)
        ET.SubElement(j, "child", link=self.root)
        ET.SubElement(j, "origin", xyz=" ".join(repr(float(v)) for v in xyz), rpy="0 0 0")
        root.insert(1, j)
        return RobotTree(ET.tostring(root, encoding="unicode"), self.where)

    def prefixed_text(self, prefix: str) -> str:
        """The description with every link name (and every joint's parent/child) prefixed: the
        frames robot_state_publisher would broadcast with `frame_prefix` = prefix."""
        root = ET.fromstring(ET.tostring(self._root))
        for el in root.findall("link"):
            el.set("name", prefix + el.get("name"))
        for j in root.findall("joint"):
            for tag in ("parent", "child"):
                el = j.find(tag)
                el.set("link", prefix + el.get("link"))
        return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
