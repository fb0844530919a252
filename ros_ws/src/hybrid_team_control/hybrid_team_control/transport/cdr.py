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
    of its own; an empty struct: nothing (as cyclonedds; rosidl would add a dummy uint8).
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
"""
from __future__ import annotations

import array
import keyword
import math
import numbers
import struct
import sys
import threading
from collections.abc import Mapping

import numpy as np

from . import msg_defs

__all__ = ["CdrError", "Codec", "codec", "message_class", "encode", "decode"]

_PRIM = {  # .msg primitive -> struct code (size = alignment, XCDR1)
    "bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
    "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f", "float64": "d",
}
_SIZE = {c: struct.calcsize("<" + c) for c in set(_PRIM.values())}
_RANGE = {c: (-(1 << (8 * _SIZE[c] - 1)), (1 << (8 * _SIZE[c] - 1)) - 1) for c in "bhiq"}
_RANGE.update({c: (0, (1 << (8 * _SIZE[c])) - 1) for c in "BHIQ"})
_LITTLE = sys.byteorder == "little"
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


_PACK = {c: _Packers(c) for c in _SIZE}
_DT = {c: np.dtype("<" + c) if c != "?" else np.dtype(np.bool_) for c in _SIZE}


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
    elif (isinstance(v, array.array) and _LITTLE and v.typecode == _ARRAY_CODE.get(code)
          and v.itemsize == _SIZE[code]):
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
# Layout: the fields of a type with nested structs inlined, and the static alignment analysis

class _Op:
    """One wire item: kind prim|str|parr|u8arr|pseq|sarr|sseq|marr|mseq at attribute `path`."""

    def __init__(self, kind, path, f, code=None):
        self.kind, self.path, self.f, self.code = kind, path, f, code
        self.size = _SIZE.get(code, 0)
        self.n, self.bound = f.array_size, f.upper_bound


def _layout(type_name: str, building=()):
    """(ops, structs): ops in wire order; structs = [(path, type_name, [(field, path)])] in
    post-order (children before parents), for building the decoded objects."""
    ops, structs = [], []

    def visit(t, path, chain):
        if t in chain:
            raise msg_defs.MsgDefinitionError(f"{t}: recursive message types are not supported")
        mdef = msg_defs.load(t)
        members = []
        for f in mdef.fields:
            if keyword.iskeyword(f.name):
                raise msg_defs.MsgDefinitionError(f"{t}: field name {f.name!r} is a Python keyword")
            if f.type == "wstring":
                raise msg_defs.MsgDefinitionError(
                    f"{t}: field {f.name}: wstring is not supported by the DDS backend")
            p = path + (f.name,)
            members.append((f.name, p))
            if not f.is_primitive and not f.is_array:
                visit(f.type, p, chain + (t,))
                continue
            if f.is_primitive and f.type != "string":
                code = _PRIM[f.type]
                if not f.is_array:
                    kind = "prim"
                elif f.array_size is None:
                    kind = "pseq"
                else:
                    kind = "u8arr" if f.type in ("uint8", "byte", "char") else "parr"
                ops.append(_Op(kind, p, f, code))
            elif f.type == "string":
                ops.append(_Op("str" if not f.is_array else "sseq" if f.array_size is None else "sarr", p, f))
            else:
                if f.type in chain + (t,):
                    raise msg_defs.MsgDefinitionError(f"{t}: recursive message types are not supported")
                ops.append(_Op("mseq" if f.array_size is None else "marr", p, f))
        structs.append((path, t, members))

    visit(msg_defs.normalize(type_name), (), tuple(building))
    return ops, structs


def _min_size(type_name: str) -> int:
    """A lower bound of the encoded size (no padding), to reject absurd counts before looping."""
    total = 0
    for op in _layout(type_name)[0]:
        k, n = op.kind, op.n or 0
        total += {"prim": op.size, "str": 5, "parr": op.size * n, "u8arr": n, "pseq": 4, "sseq": 4,
                  "sarr": 5 * n, "mseq": 4}.get(k, 0)
        if k == "marr":
            total += n * _min_size(op.f.type)
    return total


def _align(state, a):
    """(static pad or None for a run-time one, new state); state = (m, r): pos = r (mod m)."""
    m, r = state
    if a == 1:
        return 0, state
    if m >= a:
        pad = -r % a
        return pad, (m, (r + pad) % m)
    return None, (a, 0)


def _adv(state, k):
    return state[0], (state[1] + k) % state[0]


def _join(s1, s2):
    m = min(s1[0], s2[0])
    while m > 1 and s1[1] % m != s2[1] % m:
        m //= 2
    return m, s1[1] % m


_UNKNOWN = (1, 0)


# ----------------------------------------------------------------------------------------------
# Code generation

class _Src:
    def __init__(self):
        self.lines = []

    def __call__(self, indent, line):
        self.lines.append("    " * indent + line)

    def text(self):
        return "\n".join(self.lines) + "\n"


def _ename(f):
    return f.type if f.is_primitive else f.type.split("/")[-1]


class _Emit:
    """What the encoder and the decoder generators share: temporaries, the traced variant's field
    markers and try/except frame, the checks both emit, and where a primitive goes in a packed run."""

    def __init__(self, src, trace):
        self.src, self.trace, self.ind, self._n = src, trace, 1, 0

    def tmp(self) -> str:
        self._n += 1
        return f"t{self._n}"

    def open(self) -> None:
        """The traced variant's frame: `w` names the field being processed."""
        if self.trace:
            self.src(1, "w = ''")
            self.src(1, "try:")
            self.ind = 2

    def close(self) -> None:
        """Every failure inside the frame becomes a _FieldError naming `w`."""
        if self.trace:
            for indent, line in ((1, "except _FieldError:"), (2, "raise"), (1, "except _Bad as e:"),
                                 (2, "raise _FieldError(w + e.sub, e.msg) from None"),
                                 (1, "except Exception as e:"),
                                 (2, "raise _FieldError(_where(w, e), _describe(e)) from None")):
                self.src(indent, line)

    def marker(self, op, suffix: str = "") -> None:
        if self.trace:
            self.src(self.ind, f"w = {'.'.join(op.path)!r}{suffix}")

    def item_marker(self, op, i: str, ind: int) -> None:
        if self.trace:
            self.src(ind, f"w = {'.'.join(op.path)!r} + '[%d]' % {i}")

    def bound_check(self, n: str, op) -> None:
        if op.bound is not None:
            self.src(self.ind, f"if {n} > {op.bound}: raise _Bad('%d elements exceed the bound {op.bound}' % {n})")

    def element(self, ind: int, call: str) -> None:
        """A nested message's generated function; traced, its failure is named under this element."""
        if self.trace:
            self.src(ind, "try:")
            self.src(ind + 1, call)
            self.src(ind, "except _FieldError as e:")
            self.src(ind + 1, "raise _FieldError(w + '.' + e.path if e.path else w, e.msg) from None")
        else:
            self.src(ind, call)

    def prim_slot(self, state, op, flush, pad) -> tuple:
        """(static pad, new state) of a primitive joining the packed run; a run-time pad (or the
        traced variant, one field per run) closes the run first."""
        p, st = _align(state, op.size)
        if p is None or self.trace:
            flush()
            if p is None:
                pad(None, op.size)
                p = 0
        return p, _adv(st, op.size)


def _gen_encode(src, fn, type_name, ops, entry, trace, root, elem_fns):
    """Emit an encoder. root: `fn(m) -> bytearray`; element: `fn(b, m)` appending to b."""
    if root:
        src(0, f"def {fn}(m):")
        src(1, "b = bytearray(_HDR)")
    else:
        src(0, f"def {fn}(b, m):")
    em = _Emit(src, trace)
    em.open()
    ind, tmp, marker = em.ind, em.tmp, em.marker
    objs = {(): "m"}

    def obj(path):
        if path not in objs:
            parent = obj(path[:-1])
            name = f"o{len(objs)}"
            if trace:                      # a missing attribute here is the parent's fault
                src(ind, f"w = {'.'.join(path[:-1])!r}")
            src(ind, f"{name} = {parent}.{path[-1]}")
            objs[path] = name
        return objs[path]

    def expr(op):
        return f"{obj(op.path[:-1])}.{op.path[-1]}"

    run = []                                   # pending [(pad, code, arg expression)]

    def flush():
        if run:
            fmt = "<" + "".join("x" * pad + code for pad, code, _ in run)
            name = f"_S{len(ns_structs)}"
            ns_structs[name] = struct.Struct(fmt).pack
            src(ind, f"b += {name}({', '.join(a for _, _, a in run)})")
            run.clear()

    ns_structs = src.structs

    def pad(p, a, i=ind):
        if p is None:
            src(i, f"b += _P{a}[len(b) & {a - 1}]")
        elif p:
            src(i, f"b += _Z[{p}]")

    state = entry
    for op in ops:
        f, tname = op.f, _ename(op.f)
        if op.kind == "prim":
            p, state = em.prim_slot(state, op, flush, pad)
            e = expr(op)                       # parent fetches first: they set their own marker
            marker(op)
            if f.type == "byte":
                e = f"_cbyte({e})"
            if trace:
                e = f"_t_scalar({e}, {op.code!r}, {tname!r})"
            elif f.type == "bool":
                e = f"_cb({e})"
            run.append((p, op.code, e))
            if trace:
                flush()
            continue
        flush()
        e = expr(op)
        marker(op)
        v = tmp()
        src(ind, f"{v} = {e}")
        if op.kind == "str":
            p, state = _align(state, 4)
            if trace:
                src(ind, f"{v} = _string({v})")
            else:
                src(ind, f"{v} = {v}.encode()")
                src(ind, f"if 0 in {v}: raise _Bad('strings may not contain NUL')")
            pad(p, 4)
            src(ind, f"b += _U32(len({v}) + 1)")
            src(ind, f"b += {v}")
            src(ind, "b += b'\\x00'")
            state = _UNKNOWN
        elif op.kind in ("pseq", "parr"):
            n, x = tmp(), tmp()
            if trace:
                src(ind, f"_t_seq({v}, {op.code!r}, {tname!r}, {op.n!r}, {op.bound!r})")
            if op.code == "?":
                src(ind, f"{n}, {x} = _seq_bytes({v}, '?')")
            else:
                dt = f"_DT_{op.code}"
                src(ind, f"if {v}.__class__ is _ndarray and {v}.dtype is {dt} and {v}.ndim == 1:")
                src(ind + 1, f"{n} = len({v}); {x} = {v}.tobytes()")
                src(ind, f"elif {v}.__class__ is list:")
                src(ind + 1, f"{n} = len({v}); {x} = _PACK_{op.code}[{n}](*{v})")
                src(ind, "else:")
                src(ind + 1, f"{n}, {x} = _seq_bytes({v}, {op.code!r})")
            if op.kind == "parr":
                src(ind, f"if {n} != {op.n}: raise _Bad('expected exactly {op.n} elements, got %d' % {n})")
                p, st = _align(state, op.size) if op.n else (0, state)
                pad(p, op.size)
                src(ind, f"b += {x}")
                state = _adv(st, op.size * op.n)
            else:
                em.bound_check(n, op)
                p, state = _align(state, 4)
                pad(p, 4)
                src(ind, f"b += _U32({n})")
                state = _adv(state, 4)
                if op.size > 1:
                    src(ind, f"if {n}:")
                    p, st = _align(state, op.size)
                    pad(p, op.size, ind + 1)
                    src(ind + 1, f"b += {x}")
                    state = _join(state, (min(st[0], op.size), 0))
                else:
                    src(ind, f"b += {x}")
                    state = _UNKNOWN
        elif op.kind == "u8arr":
            x = tmp()
            if trace:
                src(ind, f"_t_seq({v}, 'B', {tname!r}, {op.n}, None)")
            src(ind, f"{x} = {v} if {v}.__class__ is bytes else _u8_bytes({v})")
            src(ind, f"if len({x}) != {op.n}: raise _Bad('expected exactly {op.n} bytes, got %d' % len({x}))")
            src(ind, f"b += {x}")
            state = _adv(state, op.n)
        else:                                               # strings / messages, repeated
            is_str = op.kind in ("sseq", "sarr")
            what = "str" if is_str else op.f.type
            src(ind, f"_t_items({v}, {what!r})" if trace else
                f"if {v}.__class__ is str or isinstance({v}, (bytes, bytearray, _Mapping)): "
                f"raise _Bad('expected a sequence, got %s' % type({v}).__name__)")
            n = tmp()
            src(ind, f"{n} = len({v})")
            if op.kind in ("sarr", "marr"):
                src(ind, f"if {n} != {op.n}: raise _Bad('expected exactly {op.n} elements, got %d' % {n})")
            else:
                em.bound_check(n, op)
                p, state = _align(state, 4)
                pad(p, 4)
                src(ind, f"b += _U32({n})")
            i, x = tmp(), tmp()
            src(ind, f"for {i}, {x} in enumerate({v}):")
            em.item_marker(op, i, ind + 1)
            if is_str:
                if trace:
                    src(ind + 1, f"{x} = _string({x})")
                else:
                    src(ind + 1, f"{x} = {x}.encode()")
                    src(ind + 1, f"if 0 in {x}: raise _Bad('strings may not contain NUL')")
                src(ind + 1, "b += _P4[len(b) & 3]")
                src(ind + 1, f"b += _U32(len({x}) + 1)")
                src(ind + 1, f"b += {x}")
                src(ind + 1, "b += b'\\x00'")
            else:
                em.element(ind + 1, f"{elem_fns(op.f.type)}(b, {x})")
            state = _UNKNOWN
    flush()
    em.close()
    if root:
        src(1, "return b")
    src(0, "")


def _gen_decode(src, fn, type_name, ops, structs, entry, trace, root, elem_fns, endian):
    """Emit a decoder. root: `fn(d) -> msg` (d: bytes incl. the header, L/p set here);
    element: `fn(d, p, L) -> (msg, p)`."""
    E = endian
    if root:
        src(0, f"def {fn}(d):")
        src(1, "L = len(d)")
        src(1, "p = 4")
    else:
        src(0, f"def {fn}(d, p, L):")
    em = _Emit(src, trace)
    em.open()
    ind, tmp, marker = em.ind, em.tmp, em.marker
    var = {}
    run = []                                 # pending [(pad, code, var)]

    def flush():
        if run:
            fmt = E + "".join("x" * pad + code for pad, code, _ in run)
            name = f"_S{len(src.structs)}"
            src.structs[name] = struct.Struct(fmt).unpack_from
            names = ", ".join(v for _, _, v in run)
            src(ind, f"{names}, = {name}(d, p)")
            src(ind, f"p += {struct.calcsize(fmt)}")
            run.clear()

    def pad(p, a, i=ind):
        if p is None:
            src(i, {2: "p += p & 1", 4: "p += -p & 3", 8: "p += (4 - p) & 7"}[a])
        elif p:
            src(i, f"p += {p}")

    def u32(into):
        src(ind, f"{into}, = _U32F{E == '>' and 'B' or 'L'}(d, p)")
        src(ind, "p += 4")

    conv = ".copy()" if (E == "<") == _LITTLE else ".astype(_DTN_{})"
    state = entry
    for op in ops:
        v = f"v{len(var)}"
        var[op.path] = v
        if op.kind == "prim":
            p, state = em.prim_slot(state, op, flush, pad)
            marker(op)
            run.append((p, op.code, v))
            if trace:
                flush()
            continue
        flush()
        marker(op)
        if op.kind == "str":
            p, state = _align(state, 4)
            pad(p, 4)
            n, e = tmp(), tmp()
            u32(n)
            src(ind, f"{e} = p + {n}")
            src(ind, f"if {n} == 0 or {e} > L: raise _Bad('bad string length %d' % {n})")
            src(ind, f"if d[{e} - 1]: raise _Bad('string not NUL-terminated')")
            src(ind, f"{v} = d[p:{e} - 1]")
            src(ind, f"if 0 in {v}: raise _Bad('string contains NUL')")
            src(ind, f"{v} = {v}.decode()")
            src(ind, f"p = {e}")
            state = _UNKNOWN
        elif op.kind in ("pseq", "parr"):
            dt, c = f"_DT{E == '>' and 'B' or 'L'}_{op.code}", op.code
            if c == "?":
                dt, fix = "_DT_u1", " != 0"
            else:
                fix = conv.format(c)
            if op.kind == "parr":
                p, st = _align(state, op.size) if op.n else (0, state)
                pad(p, op.size)
                e = tmp()
                src(ind, f"{e} = p + {op.size * op.n}")
                src(ind, f"if {e} > L: raise _Bad('truncated data: {op.n} elements need {op.size * op.n} "
                         f"bytes at offset %d, have %d' % (p, L))")
                src(ind, f"{v} = _frombuffer(d, {dt}, {op.n}, p){fix}")
                src(ind, f"p = {e}")
                state = _adv(st, op.size * op.n)
            else:
                p, state = _align(state, 4)
                pad(p, 4)
                n = tmp()
                u32(n)
                state = _adv(state, 4)
                em.bound_check(n, op)
                src(ind, f"if {n}:")
                p, st = _align(state, op.size)
                pad(p, op.size, ind + 1)
                e = tmp()
                src(ind + 1, f"{e} = p + {n} * {op.size}")
                src(ind + 1, f"if {e} > L: raise _Bad('truncated data: %d elements need %d bytes at offset %d, "
                             f"have %d' % ({n}, {n} * {op.size}, p, L))")
                src(ind + 1, f"{v} = _frombuffer(d, {dt}, {n}, p){fix}")
                src(ind + 1, f"p = {e}")
                src(ind, "else:")
                src(ind + 1, f"{v} = _empty(0, _DTN_{c if c != '?' else 'b1'})")
                state = _join(state, (min(st[0], op.size), 0)) if op.size > 1 else _UNKNOWN
        elif op.kind == "u8arr":
            e = tmp()
            src(ind, f"{e} = p + {op.n}")
            src(ind, f"if {e} > L: raise _Bad('truncated data: need {op.n} bytes at offset %d, have %d' % (p, L))")
            src(ind, f"{v} = d[p:{e}]")
            src(ind, f"p = {e}")
            state = _adv(state, op.n)
        else:
            is_str = op.kind in ("sseq", "sarr")
            n = tmp()
            minsize = 5 if is_str else max(1, _min_size(op.f.type))
            if op.kind in ("sseq", "mseq"):
                p, state = _align(state, 4)
                pad(p, 4)
                u32(n)
                em.bound_check(n, op)
                src(ind, f"if {n} * {minsize} > L - p: raise _Bad('count %d does not fit in the %d bytes left' % ({n}, L - p))")
            else:
                src(ind, f"{n} = {op.n}")
            src(ind, f"{v} = []")
            i = tmp()
            src(ind, f"for {i} in range({n}):")
            em.item_marker(op, i, ind + 1)
            if is_str:
                k, e, s = tmp(), tmp(), tmp()
                src(ind + 1, "p += -p & 3")
                src(ind + 1, f"{k}, = _U32F{E == '>' and 'B' or 'L'}(d, p)")
                src(ind + 1, "p += 4")
                src(ind + 1, f"{e} = p + {k}")
                src(ind + 1, f"if {k} == 0 or {e} > L: raise _Bad('bad string length %d' % {k})")
                src(ind + 1, f"if d[{e} - 1]: raise _Bad('string not NUL-terminated')")
                src(ind + 1, f"{s} = d[p:{e} - 1]")
                src(ind + 1, f"if 0 in {s}: raise _Bad('string contains NUL')")
                src(ind + 1, f"{v}.append({s}.decode())")
                src(ind + 1, f"p = {e}")
            else:
                x = tmp()
                em.element(ind + 1, f"{x}, p = {elem_fns(op.f.type)}(d, p, L)")
                src(ind + 1, f"{v}.append({x})")
            state = _UNKNOWN
    flush()
    # build the objects, children first
    for path, t, members in structs:
        o = f"m{len(var)}"
        src.classes.setdefault(t, f"_C{len(src.classes)}")
        src(ind, f"{o} = _new({src.classes[t]})")
        for name, p in members:
            src(ind, f"{o}.{name} = {var[p]}")
        var[path] = o
    em.close()
    src(1, f"return {var[()]}" if root else f"return {var[()]}, p")
    src(0, "")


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
        src = _Src()
        src.structs, src.classes = {}, {}
        done, pending = {}, []

        def elem_fns(t):                  # element function of a nested type, generated once
            if t not in done:
                done[t] = f"_{what}_{len(done)}"
                pending.append(t)
            return done[t]

        ops, structs = _layout(self.type_name)
        if what == "enc":
            _gen_encode(src, "_root", self.type_name, ops, (8, 0), not fast, True, elem_fns)
        else:
            _gen_decode(src, "_root", self.type_name, ops, structs, (8, 0), not fast, True, elem_fns, endian)
        while pending:
            t = pending.pop()
            ops, structs = _layout(t, (self.type_name,))
            if what == "enc":
                _gen_encode(src, done[t], t, ops, _UNKNOWN, not fast, False, elem_fns)
            else:
                _gen_decode(src, done[t], t, ops, structs, _UNKNOWN, not fast, False, elem_fns, endian)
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
for _c in _SIZE:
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
