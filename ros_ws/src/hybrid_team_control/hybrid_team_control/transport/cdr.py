"""Plain CDR codec and light message classes for the native Cyclone DDS backend, generated once
per type from the `.msg` files (msg_defs), byte-identical to cyclonedds's `IdlStruct.serialize()`.

Wire format (what rmw_cyclonedds_cpp and the IdlStruct types of idl.py put on the wire: @final,
keyless, XCDR1 = OMG CDR as in DDS-XTypes 1.3 §7.4.1 "PLAIN_CDR"):
  * 4-byte encapsulation header: representation id CDR_LE `00 01`, options `00 00` (cyclonedds
    writes 0 there, not the padding count);
  * every primitive aligned to its own size (1, 2, 4, 8; XCDR1 keeps 8-byte alignment for
    int64/uint64/float64), counted from the first byte after the header;
  * string: uint32 length including the NUL, the UTF-8 bytes, NUL;
  * sequence: uint32 count, then the elements (a primitive element type is aligned only if the
    sequence is not empty); fixed array: the elements, no count; nested struct: inline, no padding
    of its own; a .msg without fields gets the uint8 member rosidl gives it (msg_defs.EMPTY_MEMBER).
  * `serialize()` stops at the last field's last byte; `DataWriter.write` then pads the sample
    with zeros to a multiple of 4 (`encode(msg, pad=True)` does the same).

Decoded values: float/int sequences and arrays are numpy arrays (a copy, owned by the message);
bool[] -> numpy bool; fixed uint8/byte/char arrays -> bytes; strings -> str; nested -> the light
classes below. Encoding accepts lists, tuples, numpy arrays, array.array, bytes (uint8[]) and any
object with the fields as attributes (so the IdlStruct and rosidl objects too).

Bad content raises CdrError (a ValueError) naming the type and the field. Each codec is two
generated versions of the same layout: a fast one (consecutive primitives merged into one
struct.pack/unpack), and on any failure a traced one that re-runs the message field by field to
say which field is wrong and why. Decoding never returns a partial message.

This module is the runtime: the helpers the generated code calls, the light message classes and
`Codec`, which compiles the source that cdr_codegen.py writes from the type's layout.
"""
from __future__ import annotations

import array
import keyword
import math
import numbers
import struct
import threading
from collections.abc import Mapping

import numpy as np

from . import msg_defs
from .cdr_codegen import CODE_SIZES, HOST_LITTLE, generate_source

__all__ = ["CdrError", "Codec", "codec", "message_class", "encode", "decode"]

_RANGE = {c: (-(1 << (8 * CODE_SIZES[c] - 1)), (1 << (8 * CODE_SIZES[c] - 1)) - 1) for c in "bhiq"}
_RANGE.update({c: (0, (1 << (8 * CODE_SIZES[c])) - 1) for c in "BHIQ"})
_ARRAY_CODE = {"d": "d", "f": "f", "b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I",
               "q": "q", "Q": "Q"}                      # array.array typecodes of the same size
_HDR_LE = b"\x00\x01\x00\x00"                           # CDR_LE, options 0 (as cyclonedds)
_U32 = struct.Struct("<I").pack
_Z = [b"\0" * k for k in range(8)]
_P2 = [b"", b"\0"]                                      # pad to 2/4/8 from the payload start,
_P4 = [_Z[-k % 4] for k in range(4)]                    # indexed by len(buffer) & (a - 1);
_P8 = [_Z[(4 - k) % 8] for k in range(8)]               # the 4-byte header is 0 mod 4, 4 mod 8


class CdrError(ValueError):
    """A message that cannot be encoded, or bytes that are not a valid CDR message of the type."""

    def __init__(self, message: str, type_name: str = "", field: str = ""):
        super().__init__(message)
        self.type_name, self.field = type_name, field


class _Bad(Exception):
    """A check failed (`sub` is relative to the current field, e.g. '[3]')."""

    def __init__(self, msg: str, sub: str = ""):
        super().__init__(msg)
        self.msg, self.sub = msg, sub


class _FieldError(Exception):
    def __init__(self, path: str, msg: str):
        super().__init__(f"{path}: {msg}")
        self.path, self.msg = path, msg


def _tn(v) -> str:
    text = repr(v)
    return f"{type(v).__name__} {text[:40] + '...' if len(text) > 40 else text}"


def _where(w: str, exc: BaseException) -> str:
    """The field to blame: for a missing attribute, the object that lacks it."""
    name = getattr(exc, "name", None) if isinstance(exc, AttributeError) else None
    if name and (w == name or w.endswith("." + name)):
        return w[:-len(name)].rstrip(".")
    return w


def _describe(exc: BaseException) -> str:
    if isinstance(exc, AttributeError) and getattr(exc, "name", None):
        return f"expected a message with field {exc.name!r}, got {_tn(getattr(exc, 'obj', None))}"
    if isinstance(exc, struct.error) and "unpack" in str(exc):
        return f"truncated data ({exc})"
    if isinstance(exc, UnicodeDecodeError):
        return f"not valid UTF-8 ({exc.reason} at byte {exc.start})"
    return f"{type(exc).__name__}: {exc}"


# ----------------------------------------------------------------------------------------------
# Value helpers (used by the generated code)

class _Packers(dict):
    """n -> struct.Struct('<{n}{code}').pack, cached for small n."""

    def __init__(self, code):
        super().__init__()
        self.code = code

    def __missing__(self, n):
        pack = struct.Struct(f"<{n}{self.code}").pack
        if n <= 512:
            self[n] = pack
        return pack


_PACK = {c: _Packers(c) for c in CODE_SIZES}
_DT = {c: np.dtype("<" + c) if c != "?" else np.dtype(np.bool_) for c in CODE_SIZES}


def _cb(v):
    """bool field: True/False, numpy bool, or an integer 0/1."""
    if v is True or v is False:
        return v
    if isinstance(v, np.bool_) or (isinstance(v, numbers.Integral) and int(v) in (0, 1)):
        return bool(v)
    raise _Bad(f"expected a bool, got {_tn(v)}")


def _cbyte(v):
    """byte field: an int 0..255 or a bytes of length 1 (rosidl's representation)."""
    if isinstance(v, (bytes, bytearray)) and len(v) == 1:
        return v[0]
    return v


def _seq_bytes(v, code):
    """(count, little-endian bytes) of a primitive sequence, for the inputs the inline fast paths
    do not take. Element conversion follows struct (as cyclonedds): floats accept ints."""
    if isinstance(v, np.ndarray):
        if v.ndim != 1:
            raise _Bad(f"expected a 1-D array, got shape {v.shape}")
        if v.dtype == _DT[code] and code != "?":
            return len(v), v.tobytes()
        if v.dtype.kind not in "biuf":
            raise _Bad(f"expected numbers, got an array of {v.dtype}")
        v = v.tolist()
    elif isinstance(v, (bytes, bytearray)) and code == "B":
        return len(v), bytes(v)
    elif isinstance(v, (str, bytes, bytearray, Mapping)):
        raise _Bad(f"expected a sequence, got {_tn(v)}")
    elif isinstance(v, memoryview):
        v = v.tolist()
    elif (isinstance(v, array.array) and HOST_LITTLE and v.typecode == _ARRAY_CODE.get(code)
          and v.itemsize == CODE_SIZES[code]):
        return len(v), v.tobytes()
    else:
        v = list(v)
    if code == "?":
        v = [_cb(x) for x in v]
    return len(v), _PACK[code][len(v)](*v)


def _u8_bytes(v):
    """Fixed uint8/byte/char array -> bytes."""
    if isinstance(v, (bytes, bytearray)):
        return bytes(v)
    if isinstance(v, (str, Mapping)):
        raise _Bad(f"expected bytes or a sequence of integers, got {_tn(v)}")
    if isinstance(v, np.ndarray):
        if v.ndim != 1:
            raise _Bad(f"expected a 1-D array, got shape {v.shape}")
        if v.dtype == np.uint8:
            return v.tobytes()
        v = v.tolist()
    elif isinstance(v, memoryview):
        v = v.tolist()
    return bytes(list(v))           # ValueError/TypeError outside 0..255 or for non-integers


def _string(v):
    """str -> UTF-8 bytes (checked: the traced encoder)."""
    if not isinstance(v, str):
        raise _Bad(f"expected a str, got {_tn(v)}")
    try:
        data = v.encode()
    except UnicodeEncodeError as exc:
        raise _Bad(f"not encodable as UTF-8 ({exc.reason})") from None
    if 0 in data:
        raise _Bad("strings may not contain NUL")
    return data


def _t_scalar(v, code, tname):
    """Checked scalar (the traced encoder): the value struct will pack, or _Bad."""
    if code == "?":
        return _cb(v)
    if code in "fd":
        if isinstance(v, numbers.Real):
            x = float(v)
            if code == "f" and math.isfinite(x) and abs(x) > 3.4028235677973366e38:
                raise _Bad(f"{x!r} out of float32 range")
            return x
        raise _Bad(f"expected a number ({tname}), got {_tn(v)}")
    if isinstance(v, numbers.Integral):
        lo, hi = _RANGE[code]
        if not lo <= int(v) <= hi:
            raise _Bad(f"{int(v)} out of {tname} range [{lo}, {hi}]")
        return v
    raise _Bad(f"expected an integer ({tname}), got {_tn(v)}")


def _t_seq(v, code, tname, fixed, bound):
    """Check a primitive sequence/array element by element (the traced encoder)."""
    if isinstance(v, (bytes, bytearray)) and code == "B":
        items = list(v)
    elif isinstance(v, (str, bytes, bytearray, Mapping)) or not hasattr(v, "__len__"):
        raise _Bad(f"expected a sequence of {tname}, got {_tn(v)}")
    elif isinstance(v, np.ndarray) and v.ndim != 1:
        raise _Bad(f"expected a 1-D sequence of {tname}, got an array of shape {v.shape}")
    else:
        items = list(v)
    _t_len(len(items), fixed, bound)
    for i, x in enumerate(items):
        try:
            _t_scalar(x, code, tname)
        except _Bad as e:
            raise _Bad(e.msg, f"[{i}]") from None


def _t_len(n, fixed, bound):
    if fixed is not None and n != fixed:
        raise _Bad(f"expected exactly {fixed} elements, got {n}")
    if bound is not None and n > bound:
        raise _Bad(f"{n} elements exceed the bound {bound}")


def _t_items(v, what):
    if isinstance(v, (str, bytes, bytearray, Mapping)) or not hasattr(v, "__len__"):
        raise _Bad(f"expected a sequence of {what}, got {_tn(v)}")
    return v



# ----------------------------------------------------------------------------------------------
# Light message classes

class _Message:
    """Base of the generated message classes: __slots__, keyword constructor, ==, repr."""
    __slots__ = ()
    __hash__ = None
    __ros_type__ = ""
    _fields: tuple = ()
    _arrays: frozenset = frozenset()

    def __eq__(self, other):
        if other.__class__ is not self.__class__:
            return NotImplemented
        arrays = self._arrays
        for name in self._fields:
            a, b = getattr(self, name), getattr(other, name)
            if name in arrays:
                if not _seq_eq(a, b):
                    return False
            elif a != b:
                return False
        return True

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(f'{n}={getattr(self, n)!r}' for n in self._fields)})"

    def __reduce__(self):                 # pickle/copy: the class is found again by its ROS type
        return _restore, (self.__ros_type__, tuple(getattr(self, n) for n in self._fields))


def _restore(type_name, values):
    msg = object.__new__(message_class(type_name))
    for name, value in zip(msg._fields, values):
        setattr(msg, name, value)
    return msg


def _seq_eq(a, b) -> bool:
    if a is b:
        return True
    try:
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            return bool(np.array_equal(np.asarray(a), np.asarray(b)))
        if isinstance(a, (bytes, bytearray)) or isinstance(b, (bytes, bytearray)):
            return bytes(a) == bytes(b)
        return list(a) == list(b)
    except (TypeError, ValueError):
        return False


def _build_class(type_name: str):
    from .idl import _parse_default
    mdef = msg_defs.load(type_name)
    ns = {"_Message": _Message}
    params, body = [], []
    for i, f in enumerate(mdef.fields):
        if keyword.iskeyword(f.name):
            raise msg_defs.MsgDefinitionError(f"{type_name}: field name {f.name!r} is a Python keyword")
        if f.type == "wstring":
            raise msg_defs.MsgDefinitionError(
                f"{type_name}: field {f.name}: wstring is not supported by the DDS backend")
        default = _parse_default(f) if f.default is not None else None
        factory = None
        if not f.is_array:
            if f.is_primitive:
                ns[f"_d{i}"] = default if default is not None else (
                    "" if f.type == "string" else False if f.type == "bool"
                    else 0.0 if f.type.startswith("float") else 0)
            else:
                ns[f"_d{i}"] = message_class(f.type)
                factory = f"_d{i}()"
        else:
            u8 = f.type in ("uint8", "byte", "char")
            if default is not None:
                ns[f"_d{i}"] = tuple(default)
                factory = f"bytearray(_d{i})" if (u8 and f.array_size is not None) else f"list(_d{i})"
            elif f.array_size is None:
                factory = "[]"
            elif u8:
                factory = f"bytearray({f.array_size})"
            elif f.is_primitive:
                zero = "''" if f.type == "string" else "False" if f.type == "bool" else (
                    "0.0" if f.type.startswith("float") else "0")
                factory = f"[{zero}] * {f.array_size}"
            else:
                ns[f"_d{i}"] = message_class(f.type)
                factory = f"[_d{i}() for _ in range({f.array_size})]"
        if factory is None:
            params.append(f"{f.name}=_d{i}")
            body.append(f"        _m_.{f.name} = {f.name}")
        else:
            params.append(f"{f.name}=None")
            body.append(f"        _m_.{f.name} = {factory} if {f.name} is None else {f.name}")
    names = tuple(f.name for f in mdef.fields)
    src = [f"class {mdef.name}(_Message):",
           f"    __slots__ = {names!r}",
           f"    def __init__(_m_{', *, ' + ', '.join(params) if params else ''}):",
           *(body or ["        pass"])]
    exec("\n".join(src) + "\n", ns)          # noqa: S102 - source generated from the .msg file
    cls = ns[mdef.name]
    cls.__module__, cls.__qualname__ = __name__, mdef.name
    cls.__doc__ = f"{mdef.type_name} (generated from {mdef.path.name})."
    cls.__ros_type__ = mdef.type_name
    cls._fields = names
    cls._arrays = frozenset(f.name for f in mdef.fields if f.is_array and f.is_primitive
                            and f.type != "string")
    for c in mdef.constants:
        if c.name in names:
            raise msg_defs.MsgDefinitionError(f"{type_name}: constant {c.name} has a field's name")
        setattr(cls, c.name, c.value)
    return cls


# ----------------------------------------------------------------------------------------------
# Codec

class Codec:
    """encode(msg, pad=False) -> bytes and decode(data) -> msg for one type; see the module doc.

    `encode(msg)` equals cyclonedds `IdlStruct.serialize()`; `encode(msg, pad=True)` is what
    `DataWriter.write` passes to Cyclone (zero-padded to a multiple of 4). `cls` is the light
    message class decode() returns."""

    def __init__(self, type_name: str):
        self.type_name = msg_defs.normalize(type_name)
        self.short = self.type_name.split("/")[-1]
        self.cls = message_class(self.type_name)
        self._be = None
        self._lock = threading.Lock()
        self._fast_enc, self.source = self._compile("enc", fast=True)
        self._trace_enc, _ = self._compile("enc", fast=False)
        self._fast_dec, _ = self._compile("dec", fast=True)
        self._trace_dec = None
        self.encode = self._make_encode()
        self.decode = self._make_decode()

    # -- generation
    def _compile(self, what, fast, endian="<"):
        """(the `_root` function, its source) of the encoder ("enc") or decoder ("dec")."""
        src = generate_source(self.type_name, what, not fast, endian)
        ns = dict(_NS)
        ns.update(src.structs)
        for t, name in src.classes.items():
            ns[name] = message_class(t)
        text = src.text()
        exec(compile(text, f"<cdr {self.type_name} {what}{'' if fast else ' traced'}>", "exec"), ns)  # noqa: S102
        return ns["_root"], text

    def _error(self, exc: _FieldError) -> CdrError:
        path = exc.path
        where = f"{self.short}.{path}" if path else self.short
        return CdrError(f"{where}: {exc.msg}", self.type_name, path)

    # -- encode
    def _make_encode(self):
        fast, cls, T = self._fast_enc, self.cls, self.type_name

        def encode(msg, pad: bool = False) -> bytes:
            """msg -> CDR bytes with the encapsulation header (see Codec)."""
            if msg.__class__ is not cls:
                other = getattr(type(msg), "__ros_type__", None)
                if other and other != T:
                    raise TypeError(f"{T}: cannot encode a {other} message")
            try:
                b = fast(msg)
            except Exception as exc:
                raise self._encode_error(msg, exc) from None
            if pad:
                b += _P4[len(b) & 3]
            return bytes(b)
        return encode

    def _encode_error(self, msg, exc) -> CdrError:
        try:
            self._trace_enc(msg)
        except _FieldError as e:
            return self._error(e)
        return CdrError(f"{self.short}: cannot encode: {_describe(exc)}", self.type_name)

    # -- decode
    def _make_decode(self):
        fast = self._fast_dec

        def decode(data):
            """CDR bytes (with the encapsulation header) -> message; CdrError if invalid."""
            d = data if data.__class__ is bytes else _as_bytes(data, self.short)
            if len(d) < 4 or d[0] != 0 or d[1] != 1:
                return self._decode_other(d)
            try:
                return fast(d)
            except Exception as exc:
                raise self._decode_error(d, exc) from None
        return decode

    def _decode_other(self, d):
        if len(d) < 4:
            raise CdrError(f"{self.short}: {len(d)} bytes is too short for a CDR message", self.type_name)
        if d[0] != 0 or d[1] not in (0, 1):
            raise CdrError(f"{self.short}: unsupported encapsulation {d[:2].hex()} (expected plain CDR "
                           "00 01 little-endian or 00 00 big-endian)", self.type_name)
        with self._lock:                               # CDR_BE: compiled on first use
            if self._be is None:
                self._be = (self._compile("dec", True, ">")[0], self._compile("dec", False, ">")[0])
        try:
            return self._be[0](d)
        except Exception as exc:
            raise self._decode_error(d, exc, self._be[1]) from None

    def _decode_error(self, d, exc, traced=None) -> CdrError:
        if traced is None:
            with self._lock:
                if self._trace_dec is None:
                    self._trace_dec = self._compile("dec", False)[0]
            traced = self._trace_dec
        try:
            traced(d)
        except _FieldError as e:
            return self._error(e)
        except Exception as e:                          # noqa: BLE001 - reported, not raised
            return CdrError(f"{self.short}: cannot decode: {_describe(e)}", self.type_name)
        return CdrError(f"{self.short}: cannot decode: {_describe(exc)}", self.type_name)


def _as_bytes(data, short):
    if isinstance(data, (bytearray, memoryview)) or isinstance(data, bytes):
        return bytes(data)
    raise TypeError(f"{short}: expected bytes, bytearray or memoryview, got {type(data).__name__}")


_NS = {
    "_HDR": _HDR_LE, "_U32": _U32, "_Z": _Z, "_P2": _P2, "_P4": _P4, "_P8": _P8, "_Bad": _Bad,
    "_FieldError": _FieldError, "_describe": _describe, "_where": _where, "_cb": _cb, "_cbyte": _cbyte,
    "_seq_bytes": _seq_bytes, "_u8_bytes": _u8_bytes, "_string": _string, "_t_scalar": _t_scalar,
    "_t_seq": _t_seq, "_t_items": _t_items, "_ndarray": np.ndarray, "_Mapping": Mapping,
    "_frombuffer": np.frombuffer, "_empty": np.empty, "_new": object.__new__,
    "_U32FL": struct.Struct("<I").unpack_from, "_U32FB": struct.Struct(">I").unpack_from,
    "_DT_u1": np.dtype(np.uint8), "_DTN_b1": np.dtype(np.bool_),
}
for _c in CODE_SIZES:
    if _c != "?":
        _NS[f"_DT_{_c}"] = _DT[_c]
        _NS[f"_DTL_{_c}"] = np.dtype("<" + _c)
        _NS[f"_DTB_{_c}"] = np.dtype(">" + _c)
        _NS[f"_DTN_{_c}"] = np.dtype("=" + _c)
        _NS[f"_PACK_{_c}"] = _PACK[_c]

_lock = threading.RLock()
_classes: dict = {}
_codecs: dict = {}


def _generated_once(store: dict, type_name: str, build):
    t = msg_defs.normalize(type_name)
    value = store.get(t)
    if value is None:
        with _lock:
            value = store.get(t)
            if value is None:
                value = store[t] = build(t)
    return value


def message_class(type_name: str):
    """The light message class of 'pkg/msg/Name' (or 'pkg/Name'), generated once."""
    return _generated_once(_classes, type_name, _build_class)


def from_mapping(type_name: str, d, where: str | None = None):
    """Nested mapping (dicts for nested messages, lists of dicts for their sequences) -> light
    message of `type_name`; a key the type does not have raises CdrError naming the field; missing
    keys keep their defaults; values are left as given, for the codec to check when it encodes."""
    mdef = msg_defs.load(type_name)
    where = where or mdef.type_name.split("/")[-1]
    msg = message_class(mdef.type_name)()
    fields = {f.name: f for f in mdef.fields}
    for key, value in d.items():
        f = fields.get(key)
        if f is None:
            raise CdrError(f"{where}.{key}: unknown field (fields: {', '.join(fields)})")
        if not f.is_primitive:
            if f.is_array:
                if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
                    raise CdrError(f"{where}.{key}: expected a sequence of {f.type}, got {type(value).__name__}")
                value = [from_mapping(f.type, v, f"{where}.{key}[{i}]") if isinstance(v, Mapping) else v
                         for i, v in enumerate(value)]
            elif isinstance(value, Mapping):
                value = from_mapping(f.type, value, f"{where}.{key}")
        setattr(msg, key, value)
    return msg


def codec(type_name: str) -> Codec:
    """The Codec of 'pkg/msg/Name' (or 'pkg/Name'), generated once."""
    return _generated_once(_codecs, type_name, Codec)


def encode(msg, type_name: str | None = None, pad: bool = False) -> bytes:
    """CDR bytes of a message (type from `type_name` or the object's __ros_type__)."""
    if type_name is None:
        from .idl import ros_type_name
        type_name = ros_type_name(msg)
    return codec(type_name).encode(msg, pad)


def decode(type_name: str, data):
    """Message of `type_name` from CDR bytes."""
    return codec(type_name).decode(data)
