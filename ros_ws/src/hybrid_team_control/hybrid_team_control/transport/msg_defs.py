"""ROS 2 `.msg` definitions: finding, parsing, and the schema text MCAP's ros2msg encoding stores.

The `.msg` files are the one source of truth: rclpy uses the classes rosidl generates from them,
the Cyclone DDS backend builds its IDL types from the parse here, and the recorder stores their text.
Search order for `<pkg>/msg/<Name>.msg`: see `search_roots` ($HYBRID_TEAM_INTERFACES_PATH, the
ament prefixes, the checkout's `ros_ws/src`, the installed `share/` folders, the bundled copies of
common_interfaces in `interfaces/`).
"""
from __future__ import annotations

import functools
import os
import re
from dataclasses import dataclass
from pathlib import Path

PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}
_HERE = Path(__file__).resolve().parent
_NAME = re.compile(r"^[a-zA-Z][a-zA-Z0-9_]*$")
_TYPE = re.compile(r"^(?P<base>[a-zA-Z][a-zA-Z0-9_/]*)(?:<=(?P<strbound>\d+))?"
                   r"(?P<array>\[(?P<bounded><=)?(?P<size>\d*)\])?$")


# the member rosidl gives a message without fields (rosidl_adapter's .msg -> .idl)
EMPTY_MEMBER = "structure_needs_at_least_one_member"


class MsgDefinitionError(ValueError):
    """A .msg file is missing or malformed."""


@dataclass(frozen=True)
class Field:
    name: str
    type: str                      # primitive name or normalized "pkg/msg/Name"
    is_array: bool = False
    array_size: int | None = None  # fixed size, or None for a sequence
    upper_bound: int | None = None # bounded sequence
    default: str | None = None

    @property
    def is_primitive(self) -> bool:
        return self.type in PRIMITIVES


@dataclass(frozen=True)
class Constant:
    name: str
    type: str
    value: object


@dataclass(frozen=True)
class MsgDef:
    type_name: str                 # "pkg/msg/Name"
    fields: tuple
    constants: tuple
    text: str
    path: Path

    @property
    def package(self) -> str:
        return self.type_name.split("/")[0]

    @property
    def name(self) -> str:
        return self.type_name.split("/")[-1]


def normalize(type_name: str, package: str | None = None) -> str:
    """'pkg/Name', 'pkg/msg/Name' or (inside `package`) 'Name' -> 'pkg/msg/Name'."""
    parts = type_name.split("/")
    if len(parts) == 1:
        if type_name == "Header":
            return "std_msgs/msg/Header"
        if package is None:
            raise MsgDefinitionError(f"type {type_name!r}: no package given")
        parts = [package, "msg", type_name]
    elif len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg" or not all(_NAME.match(p) for p in parts):
        raise MsgDefinitionError(f"type {type_name!r}: expected pkg/msg/Name")
    return "/".join(parts)


def search_roots() -> list:
    """Folders holding `<pkg>/msg/<Name>.msg`, in search order: $HYBRID_TEAM_INTERFACES_PATH; the
    `share/` of every ament prefix ($AMENT_PREFIX_PATH); the checkout's `ros_ws/src` when this
    package runs from the source tree; the `share/` of the install prefixes of this package, of the
    generated Python package `hybrid_team_msgs` and of sys.prefix (an installed hybrid_team_msgs:
    the venv `./run` builds it into, a colcon or pip install; `resources.share_roots`); last, the
    common_interfaces copies bundled in `interfaces/`."""
    from .. import resources
    roots = [Path(p) for p in os.environ.get("HYBRID_TEAM_INTERFACES_PATH", "").split(os.pathsep) if p]
    roots += [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if resources.source_roots():             # ros_ws/src of the checkout this package runs from
        repo_src = _HERE.parents[2]
        if (repo_src / "hybrid_team_msgs" / "package.xml").is_file():
            roots.append(repo_src)
    own = resources.install_prefix()
    if own is not None:
        roots.append(own / "share")
    try:                                     # where rosidl installed the Python package, if anywhere
        import importlib.util
        spec = importlib.util.find_spec("hybrid_team_msgs")
        locations = list(spec.submodule_search_locations or []) if spec else []
    except (ImportError, ValueError):
        locations = []
    for loc in locations:
        prefix = resources.install_prefix(Path(loc).resolve())
        if prefix is not None:
            roots.append(prefix / "share")
    roots += resources.share_roots()         # (ament prefixes, own prefix: already in) + sys.prefix
    roots.append(_HERE / "interfaces")
    out = []
    for r in roots:
        if r not in out:
            out.append(r)
    return out


def find_msg_file(type_name: str) -> Path:
    pkg, _, name = normalize(type_name).split("/")
    tried = []
    for root in search_roots():
        p = root / pkg / "msg" / f"{name}.msg"
        if p.is_file():
            return p
        tried.append(str(p.parent))
    raise MsgDefinitionError(f"{pkg}/msg/{name}: no {name}.msg in any of: {', '.join(tried)} "
                             "(set HYBRID_TEAM_INTERFACES_PATH)")


def _parse_constant(ftype: str, value: str, where: str):
    if ftype in ("string", "wstring"):
        return value.strip()
    value = value.split("#", 1)[0].strip()
    try:
        if ftype == "bool":
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(value)
            return value.lower() in ("true", "1")
        if ftype.startswith("float"):
            return float(value)
        return int(value, 0)
    except ValueError:
        raise MsgDefinitionError(f"{where}: constant value {value!r} is not a {ftype}") from None


def parse(text: str, type_name: str, path: Path | None = None) -> MsgDef:
    """Parse .msg text (fields, constants, defaults) for `type_name` ('pkg/msg/Name')."""
    type_name = normalize(type_name)
    pkg = type_name.split("/")[0]
    fields, constants, names = [], [], set()
    for lineno, raw in enumerate(text.splitlines(), start=1):
        where = f"{path or type_name}:{lineno}"
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        m = re.match(r"^(\S+)\s+([A-Za-z][A-Za-z0-9_]*)\s*=\s*(.*)$", line)
        if m:                                        # constant
            ftype, name, value = m.groups()
            if ftype not in PRIMITIVES:
                raise MsgDefinitionError(f"{where}: constant {name} must have a primitive type")
            constants.append(Constant(name, ftype, _parse_constant(ftype, value, where)))
            continue
        line = line.split("#", 1)[0].strip()
        parts = line.split(None, 2)
        if len(parts) < 2:
            raise MsgDefinitionError(f"{where}: expected 'type name [default]', got {raw!r}")
        tspec, name = parts[0], parts[1]
        default = parts[2].strip() if len(parts) == 3 else None
        mt = _TYPE.match(tspec)
        if not mt or not _NAME.match(name):
            raise MsgDefinitionError(f"{where}: bad field {raw.strip()!r}")
        if name in names:
            raise MsgDefinitionError(f"{where}: duplicate field {name!r}")
        names.add(name)
        base = mt.group("base")
        base = base if base in PRIMITIVES else normalize(base, pkg)
        is_array = mt.group("array") is not None
        size, bounded = mt.group("size"), mt.group("bounded")
        fields.append(Field(name, base, is_array,
                            int(size) if (is_array and size and not bounded) else None,
                            int(size) if (is_array and bounded) else None, default))
    if not fields:       # as rosidl does (an IDL struct needs a member): std_msgs/Empty is one uint8 on the wire
        fields.append(Field(EMPTY_MEMBER, "uint8"))
    return MsgDef(type_name, tuple(fields), tuple(constants), text, path or Path(type_name))


@functools.lru_cache(maxsize=None)
def load(type_name: str) -> MsgDef:
    path = find_msg_file(type_name)
    return parse(path.read_text(), normalize(type_name), path)


def dependencies(type_name: str) -> list:
    """Nested message types used by `type_name`, depth-first, each once, in first-use order."""
    out, seen = [], {normalize(type_name)}

    def visit(t):
        for f in load(t).fields:
            if not f.is_primitive and f.type not in seen:
                seen.add(f.type)
                out.append(f.type)
                visit(f.type)
    visit(normalize(type_name))
    return out


def schema_text(type_name: str) -> str:
    """The ros2msg schema text that rosbag2/MCAP store: the message's own .msg text, then for every
    nested type a line of 80 '=', 'MSG: pkg/Name' and its .msg text."""
    parts = [load(type_name).text.rstrip("\n")]
    for dep in dependencies(type_name):
        pkg, _, name = dep.split("/")
        parts.append("=" * 80 + f"\nMSG: {pkg}/{name}\n" + load(dep).text.rstrip("\n"))
    return "\n".join(parts) + "\n"


def dds_type_name(type_name: str) -> str:
    """'pkg/msg/Name' -> 'pkg::msg::dds_::Name_' (rmw_cyclonedds_cpp's type naming)."""
    pkg, sub, name = normalize(type_name).split("/")
    return f"{pkg}::{sub}::dds_::{name}_"


def dds_topic_name(topic: str) -> str:
    """'/ns/name' -> 'rt/ns/name' (ROS 2 topic prefix on DDS)."""
    if not topic.startswith("/") or "//" in topic or topic.endswith("/") and topic != "/":
        raise ValueError(f"topic {topic!r}: expected a fully qualified name like /team1/leader/state")
    return "rt" + topic
