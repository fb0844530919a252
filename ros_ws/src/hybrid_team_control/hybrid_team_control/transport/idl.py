"""Cyclone DDS types generated at run time from the `.msg` files, laid out as rmw_cyclonedds_cpp
puts them on the wire: struct `pkg::msg::dds_::Name_`, @final, keyless, plain CDR (XCDR1).

Also `to_dict` / `from_dict`, which work on the message objects of both backends (these IDL
dataclasses, the light classes of cdr.py that DdsNode.message_type returns, or rosidl-generated
rclpy classes).
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import importlib
import threading
from collections.abc import Mapping

from . import msg_defs

_lock = threading.RLock()

_SIMPLE = {  # .msg primitive -> (cyclonedds type name, python default)
    "bool": ("bool", False), "byte": ("byte", 0), "char": ("uint8", 0),
    "int8": ("int8", 0), "uint8": ("uint8", 0), "int16": ("int16", 0), "uint16": ("uint16", 0),
    "int32": ("int32", 0), "uint32": ("uint32", 0), "int64": ("int64", 0), "uint64": ("uint64", 0),
    "float32": ("float32", 0.0), "float64": ("float64", 0.0), "string": ("str", ""),
}


def _scalar_type(prim: str):
    from cyclonedds.idl import types as t
    name = _SIMPLE[prim][0]
    return {"bool": bool, "str": str}.get(name) or getattr(t, name)


def _parse_default(f: msg_defs.Field):
    """A .msg field default ('1.5', '[1, 2]', '"abc"', 'true') as a Python value."""
    text = f.default.strip()
    if f.type in ("string", "wstring") and not f.is_array:
        return ast.literal_eval(text) if text[:1] in "'\"" else text
    text = text.replace("true", "True").replace("false", "False")
    value = ast.literal_eval(text)
    if f.type.startswith("float"):
        value = [float(v) for v in value] if f.is_array else float(value)
    return list(value) if f.is_array else value


def _field_spec(f: msg_defs.Field):
    """(cyclonedds annotation, dataclasses.field) for one .msg field."""
    from cyclonedds.idl import types as t
    if f.type == "wstring":
        raise msg_defs.MsgDefinitionError(f"field {f.name}: wstring is not supported by the DDS backend")
    if f.is_primitive:
        elem, zero = _scalar_type(f.type), _SIMPLE[f.type][1]
        make_zero = (lambda z=zero: z)
    else:
        elem = message_type(f.type)
        make_zero = elem
    if not f.is_array:
        ann = elem
        if f.default is not None:
            value = _parse_default(f)
            return ann, dataclasses.field(default=value)
        if f.is_primitive:
            return ann, dataclasses.field(default=make_zero())
        return ann, dataclasses.field(default_factory=make_zero)
    if f.array_size is not None:
        ann = t.array[elem, f.array_size]
        if f.type in ("uint8", "byte", "char"):
            init = (lambda n=f.array_size: bytearray(n))      # cyclonedds packs these as bytes
        else:
            init = (lambda n=f.array_size, z=make_zero: [z() for _ in range(n)])
    else:
        ann = t.sequence[elem, f.upper_bound] if f.upper_bound else t.sequence[elem]
        init = list
    if f.default is not None:
        value = _parse_default(f)
        if f.array_size is not None and f.type in ("uint8", "byte", "char"):
            init = (lambda v=value: bytearray(v))
        else:
            init = (lambda v=value: list(v))
    return ann, dataclasses.field(default_factory=init)


@functools.lru_cache(maxsize=None)
def _message_type(type_name: str):
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl._main import IdlMeta

    mdef = msg_defs.load(type_name)
    cls_name = mdef.name
    ns = IdlMeta.__prepare__(cls_name, (IdlStruct,), typename=msg_defs.dds_type_name(type_name))
    try:
        for f in mdef.fields:
            ns["__annotations__"][f.name], ns[f.name] = _field_spec(f)
    except BaseException:
        from cyclonedds.idl._main import IDLNamespaceScope
        IDLNamespaceScope.exit()
        raise
    ns["__idl_annotations__"]["extensibility"] = "final"
    ns["__idl_annotations__"]["xcdrv2"] = False          # XCDR1 only = ROS 2's CDR
    for c in mdef.constants:
        ns[c.name] = c.value
    ns["__ros_type__"] = mdef.type_name
    ns["__module__"] = __name__
    ns["__qualname__"] = cls_name
    cls = dataclasses.dataclass(IdlMeta(cls_name, (IdlStruct,), ns))
    cls.__idl__.populate()
    return cls


def message_type(type_name: str):
    """The cyclonedds IdlStruct class for 'pkg/msg/Name' (or 'pkg/Name'), cached."""
    with _lock:
        return _message_type(msg_defs.normalize(type_name))


def ros_type_name(msg_or_cls) -> str:
    """'pkg/msg/Name' of a message object or class of either backend."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    name = getattr(cls, "__ros_type__", None)
    if name:
        return name
    pkg = cls.__module__.split(".")[0]       # rosidl: pkg.msg._agent_state.AgentState
    return f"{pkg}/msg/{cls.__name__}"


def rosidl_message_type(type_name: str):
    """The rosidl-generated Python class (`import pkg.msg`), for the rclpy backend."""
    pkg, _, name = msg_defs.normalize(type_name).split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _plain(value, f: msg_defs.Field):
    if not f.is_primitive:
        if f.is_array:
            return [to_dict(v, f.type) for v in value]
        return to_dict(value, f.type)
    if f.is_array:
        if f.type in ("uint8", "byte", "char") and isinstance(value, (bytes, bytearray, memoryview)):
            return bytes(value)
        tolist = getattr(value, "tolist", None)        # numpy arrays (cdr.py), array.array (rosidl)
        if tolist is not None:
            return tolist()
        return [v.item() if hasattr(v, "item") else v for v in value]
    if f.type == "byte" and isinstance(value, (bytes, bytearray)):
        return value[0]
    return value.item() if hasattr(value, "item") else value


def to_dict(msg, type_name: str | None = None) -> dict:
    """Message (either backend, or anything with the fields as attributes) -> nested dict of plain
    Python values: lists for float/int arrays, bytes for uint8/byte arrays, dicts for nested."""
    mdef = msg_defs.load(type_name or ros_type_name(msg))
    get = msg.__getitem__ if isinstance(msg, Mapping) else functools.partial(getattr, msg)
    return {f.name: _plain(get(f.name), f) for f in mdef.fields}


def from_dict(type_name: str, d, resolve=None):
    """Nested dict (or attribute object) -> message of class `resolve(type_name)` (default: the
    DDS class of `message_type`; pass `node.message_type` for the node's backend). Missing keys
    keep their defaults."""
    resolve = resolve or message_type
    mdef = msg_defs.load(type_name)
    msg = resolve(mdef.type_name)()
    is_map = isinstance(d, Mapping)
    for f in mdef.fields:
        if is_map:
            if f.name not in d:
                continue
            value = d[f.name]
        elif hasattr(d, f.name):
            value = getattr(d, f.name)
        else:
            continue
        if not f.is_primitive:
            value = ([from_dict(f.type, v, resolve) for v in value] if f.is_array
                     else from_dict(f.type, value, resolve))
        elif f.is_array:
            if f.type in ("uint8", "byte", "char") and f.array_size is not None:
                value = bytearray(value) if getattr(msg, "__ros_type__", None) else value
            elif not isinstance(value, (bytes, bytearray)):
                value = list(value)
        setattr(msg, f.name, value)
    return msg
