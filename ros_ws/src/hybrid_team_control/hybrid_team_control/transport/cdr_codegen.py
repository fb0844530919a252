"""The code generator of the CDR codec (cdr.py): a type's wire layout (its fields with the nested
structs inlined, and what is known statically of each one's alignment) and the Python source of its
encoders and decoders, generated once per type from the `.msg` files (msg_defs).

`generate_source(type_name, "enc" or "dec", trace, endian)` returns the source text (`_root`, then
one function per nested type that stands in a sequence or an array), the struct functions of its
packed runs (`_S0`, `_S1`, ...) and the light classes its decoder builds (`_C0`, ...); cdr.Codec
binds those and the runtime helpers of cdr.py (`cdr._NS`) and compiles it. The fast variant merges
consecutive primitives into one struct.pack/unpack; the traced one (`trace=True`) handles one field
at a time and keeps the field being processed in `w`, to name it in the error.
"""
from __future__ import annotations

import keyword
import struct
import sys

from . import msg_defs

__all__ = ["PRIM_CODES", "CODE_SIZES", "HOST_LITTLE", "generate_source"]

PRIM_CODES = {  # .msg primitive -> struct code (size = alignment, XCDR1)
    "bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
    "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f", "float64": "d",
}
CODE_SIZES = {c: struct.calcsize("<" + c) for c in set(PRIM_CODES.values())}
HOST_LITTLE = sys.byteorder == "little"


# ----------------------------------------------------------------------------------------------
# Layout: the fields of a type with nested structs inlined, and the static alignment analysis

class _Op:
    """One wire item: kind prim|str|parr|u8arr|pseq|sarr|sseq|marr|mseq at attribute `path`."""

    def __init__(self, kind, path, f, code=None):
        self.kind, self.path, self.f, self.code = kind, path, f, code
        self.size = CODE_SIZES.get(code, 0)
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
                code = PRIM_CODES[f.type]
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
    """The generated lines, with the struct functions (`structs`) and classes (`classes`) they use."""

    def __init__(self):
        self.lines = []
        self.structs, self.classes = {}, {}

    def __call__(self, indent, line):
        self.lines.append("    " * indent + line)

    def text(self):
        return "\n".join(self.lines) + "\n"


def _ename(f):
    return f.type if f.is_primitive else f.type.split("/")[-1]


class _Generator:
    """What the encoder and the decoder generators share: the function's frame (and the traced
    variant's try/except and field markers), temporaries, padding, the packed run of primitives
    and the checks both emit. One instance writes one function; a subclass gives the direction's
    `head`, `value`, `primitive`, `end`, `struct_function`, `emit_run` and the `handlers`' methods."""

    endian = "<"
    runtime_pad: dict = {}              # alignment -> the line that pads to it at run time
    static_pad = ""                     # the line that skips a known number of bytes
    handlers = {                        # op kind -> the method that writes it
        "str": "string", "parr": "prim_array", "pseq": "prim_sequence", "u8arr": "u8_array",
        "sseq": "repeated", "sarr": "repeated", "mseq": "repeated", "marr": "repeated"}

    def __init__(self, src, trace, elem_fns):
        self.src, self.trace, self.elem_fns = src, trace, elem_fns
        self.ind, self._n = 1, 0
        self.run = []                   # the pending packed run: [(pad, code, expression)]
        self.state = _UNKNOWN           # what is known of the position: (m, r), pos = r (mod m)

    def function(self, fn, ops, structs, entry, root):
        """The whole function `fn` over `ops`, starting from the alignment state `entry`."""
        signature, *setup = self.head(fn, root)
        self.src(0, f"def {signature}:")
        for line in setup:
            self.src(1, line)
        self.open()
        self.state = entry
        for op in ops:
            if op.kind == "prim":
                self.primitive(op)
            else:
                self.flush()
                getattr(self, self.handlers[op.kind])(op, self.value(op))
        self.flush()
        self.end(structs, root)
        self.src(0, "")

    def emit(self, line: str, deeper: int = 0) -> None:
        self.src(self.ind + deeper, line)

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

    def marker(self, op) -> None:
        """Traced: `w` names the field about to be processed."""
        if self.trace:
            self.emit(f"w = {'.'.join(op.path)!r}")

    def item_marker(self, op, i: str) -> None:
        """Inside the loop over a sequence's elements: `w` names the element."""
        if self.trace:
            self.emit(f"w = {'.'.join(op.path)!r} + '[%d]' % {i}", 1)

    def bound_check(self, n: str, op) -> None:
        if op.bound is not None:
            self.emit(f"if {n} > {op.bound}: raise _Bad('%d elements exceed the bound {op.bound}' % {n})")

    def element(self, call: str) -> None:
        """In the loop over a sequence's elements, the call of a nested message's generated
        function; traced, its failure is named under this element."""
        if self.trace:
            self.emit("try:", 1)
            self.emit(call, 2)
            self.emit("except _FieldError as e:", 1)
            self.emit("raise _FieldError(w + '.' + e.path if e.path else w, e.msg) from None", 2)
        else:
            self.emit(call, 1)

    def pad(self, p, a: int, deeper: int = 0) -> None:
        """Pad to alignment `a`: `p` bytes known statically, or (p None) computed at run time."""
        if p is None:
            self.emit(self.runtime_pad[a], deeper)
        elif p:
            self.emit(self.static_pad.format(p), deeper)

    def align(self, a: int) -> None:
        """Pad to alignment `a` here (the state moves with it)."""
        p, self.state = _align(self.state, a)
        self.pad(p, a)

    def fixed_array_start(self, op):
        """Pad to a fixed primitive array (not if it is empty); the state after its elements."""
        p, st = _align(self.state, op.size) if op.n else (0, self.state)
        self.pad(p, op.size)
        return _adv(st, op.size * op.n)

    def elements_start(self, op):
        """Inside `if n:`, pad to a non-empty primitive sequence's elements; the state there."""
        p, st = _align(self.state, op.size)
        self.pad(p, op.size, 1)
        return st

    def after_elements(self, st, op) -> None:
        """The state after a primitive sequence: what holds both when it is empty and after its
        elements (which started at `st`; their end is aligned to their size if wider than a byte)."""
        self.state = _join(self.state, (min(st[0], op.size), 0)) if op.size > 1 else _UNKNOWN

    def prim_slot(self, op) -> int:
        """The static pad of a primitive joining the packed run (the state moves past it); a
        run-time pad (or the traced variant, one field per run) closes the run first."""
        p, st = _align(self.state, op.size)
        if p is None or self.trace:
            self.flush()
            if p is None:
                self.pad(None, op.size)
                p = 0
        self.state = _adv(st, op.size)
        return p

    def join_run(self, p: int, op, item: str) -> None:
        """Add a primitive to the packed run (traced: a run of its own)."""
        self.run.append((p, op.code, item))
        if self.trace:
            self.flush()

    def flush(self) -> None:
        """Emit the pending packed run as one struct call."""
        if self.run:
            fmt = self.endian + "".join("x" * pad + code for pad, code, _ in self.run)
            name = f"_S{len(self.src.structs)}"
            self.src.structs[name] = self.struct_function(struct.Struct(fmt))
            self.emit_run(name, fmt, [item for _, _, item in self.run])
            self.run.clear()


class _EncoderGenerator(_Generator):
    """Writes an encoder. root: `fn(m) -> bytearray` (header included); element: `fn(b, m)`,
    appending to b."""

    runtime_pad = {a: f"b += _P{a}[len(b) & {a - 1}]" for a in (2, 4, 8)}
    static_pad = "b += _Z[{}]"

    def __init__(self, src, trace, elem_fns):
        super().__init__(src, trace, elem_fns)
        self.objs = {(): "m"}

    @staticmethod
    def head(fn, root):
        return (f"{fn}(m)", "b = bytearray(_HDR)") if root else (f"{fn}(b, m)",)

    def end(self, structs, root) -> None:
        self.close()
        if root:
            self.src(1, "return b")

    @staticmethod
    def struct_function(s):
        return s.pack

    def emit_run(self, name, fmt, items) -> None:
        self.emit(f"b += {name}({', '.join(items)})")

    def obj(self, path) -> str:
        """The variable holding the (nested) message at `path`, fetched once."""
        if path not in self.objs:
            parent = self.obj(path[:-1])
            name = f"o{len(self.objs)}"
            if self.trace:                      # a missing attribute here is the parent's fault
                self.emit(f"w = {'.'.join(path[:-1])!r}")
            self.emit(f"{name} = {parent}.{path[-1]}")
            self.objs[path] = name
        return self.objs[path]

    def expr(self, op) -> str:
        return f"{self.obj(op.path[:-1])}.{op.path[-1]}"

    def value(self, op) -> str:
        """A temporary holding the field's value."""
        e = self.expr(op)
        self.marker(op)
        v = self.tmp()
        self.emit(f"{v} = {e}")
        return v

    def primitive(self, op) -> None:
        p = self.prim_slot(op)
        e = self.expr(op)                       # parent fetches first: they set their own marker
        self.marker(op)
        if op.f.type == "byte":
            e = f"_cbyte({e})"
        if self.trace:
            e = f"_t_scalar({e}, {op.code!r}, {_ename(op.f)!r})"
        elif op.f.type == "bool":
            e = f"_cb({e})"
        self.join_run(p, op, e)

    def utf8(self, v: str, deeper: int = 0) -> None:
        """v = the UTF-8 bytes of the str v (checked to hold no NUL)."""
        if self.trace:
            self.emit(f"{v} = _string({v})", deeper)
        else:
            self.emit(f"{v} = {v}.encode()", deeper)
            self.emit(f"if 0 in {v}: raise _Bad('strings may not contain NUL')", deeper)

    def put_string(self, data: str, deeper: int = 0) -> None:
        """Append a CDR string of the UTF-8 bytes `data`: length with the NUL, the bytes, NUL."""
        self.emit(f"b += _U32(len({data}) + 1)", deeper)
        self.emit(f"b += {data}", deeper)
        self.emit("b += b'\\x00'", deeper)

    def string(self, op, v) -> None:
        p, self.state = _align(self.state, 4)
        self.utf8(v)
        self.pad(p, 4)
        self.put_string(v)
        self.state = _UNKNOWN

    def prim_bytes(self, op, v):
        """(count, bytes) temporaries of the primitive sequence or array v: numpy arrays of the
        wire dtype and lists inline, anything else through _seq_bytes (traced: checked first)."""
        n, x = self.tmp(), self.tmp()
        if self.trace:
            self.emit(f"_t_seq({v}, {op.code!r}, {_ename(op.f)!r}, {op.n!r}, {op.bound!r})")
        if op.code == "?":
            self.emit(f"{n}, {x} = _seq_bytes({v}, '?')")
            return n, x
        self.emit(f"if {v}.__class__ is _ndarray and {v}.dtype is _DT_{op.code} and {v}.ndim == 1:")
        self.emit(f"{n} = len({v}); {x} = {v}.tobytes()", 1)
        self.emit(f"elif {v}.__class__ is list:")
        self.emit(f"{n} = len({v}); {x} = _PACK_{op.code}[{n}](*{v})", 1)
        self.emit("else:")
        self.emit(f"{n}, {x} = _seq_bytes({v}, {op.code!r})", 1)
        return n, x

    def exact_count(self, n: str, op) -> None:
        self.emit(f"if {n} != {op.n}: raise _Bad('expected exactly {op.n} elements, got %d' % {n})")

    def put_count(self, n: str, op) -> None:
        """A sequence's count (checked against its bound), 4-aligned."""
        self.bound_check(n, op)
        self.align(4)
        self.emit(f"b += _U32({n})")

    def prim_array(self, op, v) -> None:
        n, x = self.prim_bytes(op, v)
        self.exact_count(n, op)
        after = self.fixed_array_start(op)
        self.emit(f"b += {x}")
        self.state = after

    def prim_sequence(self, op, v) -> None:
        n, x = self.prim_bytes(op, v)
        self.put_count(n, op)
        self.state = _adv(self.state, 4)
        if op.size > 1:
            self.emit(f"if {n}:")
            st = self.elements_start(op)
            self.emit(f"b += {x}", 1)
        else:
            st = self.state
            self.emit(f"b += {x}")
        self.after_elements(st, op)

    def u8_array(self, op, v) -> None:
        x = self.tmp()
        if self.trace:
            self.emit(f"_t_seq({v}, 'B', {_ename(op.f)!r}, {op.n}, None)")
        self.emit(f"{x} = {v} if {v}.__class__ is bytes else _u8_bytes({v})")
        self.emit(f"if len({x}) != {op.n}: raise _Bad('expected exactly {op.n} bytes, got %d' % len({x}))")
        self.emit(f"b += {x}")
        self.state = _adv(self.state, op.n)

    def repeated(self, op, v) -> None:
        """Strings or messages, a sequence (count first) or a fixed array: then each element."""
        is_str = op.kind in ("sseq", "sarr")
        what = "str" if is_str else op.f.type
        self.emit(f"_t_items({v}, {what!r})" if self.trace else
                  f"if {v}.__class__ is str or isinstance({v}, (bytes, bytearray, _Mapping)): "
                  f"raise _Bad('expected a sequence, got %s' % type({v}).__name__)")
        n = self.tmp()
        self.emit(f"{n} = len({v})")
        if op.kind in ("sarr", "marr"):
            self.exact_count(n, op)
        else:
            self.put_count(n, op)
        i, x = self.tmp(), self.tmp()
        self.emit(f"for {i}, {x} in enumerate({v}):")
        self.item_marker(op, i)
        if is_str:
            self.utf8(x, 1)
            self.pad(None, 4, 1)
            self.put_string(x, 1)
        else:
            self.element(f"{self.elem_fns(op.f.type)}(b, {x})")
        self.state = _UNKNOWN


class _DecoderGenerator(_Generator):
    """Writes a decoder. root: `fn(d) -> msg` (d: bytes incl. the header; L and p set here);
    element: `fn(d, p, L) -> (msg, p)`."""

    runtime_pad = {2: "p += p & 1", 4: "p += -p & 3", 8: "p += (4 - p) & 7"}
    static_pad = "p += {}"

    def __init__(self, src, trace, elem_fns, endian):
        super().__init__(src, trace, elem_fns)
        self.endian = endian
        self.wire = "B" if endian == ">" else "L"      # the _U32F?/_DT?_ helpers of this byte order
        self.var = {}                                   # path -> the variable of its value
        self.native = ".copy()" if (endian == "<") == HOST_LITTLE else ".astype(_DTN_{})"

    @staticmethod
    def head(fn, root):
        return (f"{fn}(d)", "L = len(d)", "p = 4") if root else (f"{fn}(d, p, L)",)

    def end(self, structs, root) -> None:
        self.build_objects(structs)
        self.close()
        self.src(1, f"return {self.var[()]}" if root else f"return {self.var[()]}, p")

    @staticmethod
    def struct_function(s):
        return s.unpack_from

    def emit_run(self, name, fmt, items) -> None:
        self.emit(f"{', '.join(items)}, = {name}(d, p)")
        self.emit(f"p += {struct.calcsize(fmt)}")

    def new_var(self, op) -> str:
        v = self.var[op.path] = f"v{len(self.var)}"
        return v

    def value(self, op) -> str:
        """The variable the field's value is decoded into."""
        v = self.new_var(op)
        self.marker(op)
        return v

    def primitive(self, op) -> None:
        v = self.new_var(op)
        p = self.prim_slot(op)
        self.marker(op)
        self.join_run(p, op, v)

    def read_u32(self, into: str, deeper: int = 0) -> None:
        self.emit(f"{into}, = _U32F{self.wire}(d, p)", deeper)
        self.emit("p += 4", deeper)

    def read_string(self, n: str, e: str, s: str, store: str, deeper: int = 0) -> None:
        """A CDR string at p (4-aligned): its length into n, its end into e, its bytes (checked)
        into s, then the line `store` and p past it."""
        self.read_u32(n, deeper)
        self.emit(f"{e} = p + {n}", deeper)
        self.emit(f"if {n} == 0 or {e} > L: raise _Bad('bad string length %d' % {n})", deeper)
        self.emit(f"if d[{e} - 1]: raise _Bad('string not NUL-terminated')", deeper)
        self.emit(f"{s} = d[p:{e} - 1]", deeper)
        self.emit(f"if 0 in {s}: raise _Bad('string contains NUL')", deeper)
        self.emit(store, deeper)
        self.emit(f"p = {e}", deeper)

    def string(self, op, v) -> None:
        self.align(4)
        n, e = self.tmp(), self.tmp()
        self.read_string(n, e, v, f"{v} = {v}.decode()")
        self.state = _UNKNOWN

    def array_dtype(self, op):
        """(dtype helper, conversion suffix) of a primitive array: bool read as uint8 != 0, the
        others copied out of the buffer (in native byte order)."""
        if op.code == "?":
            return "_DT_u1", " != 0"
        return f"_DT{self.wire}_{op.code}", self.native.format(op.code)

    def check_available(self, nbytes: str, error: str, deeper: int = 0) -> str:
        """A temporary e = p + nbytes, checked not to pass the end (else `_Bad(error)`)."""
        e = self.tmp()
        self.emit(f"{e} = p + {nbytes}", deeper)
        self.emit(f"if {e} > L: raise _Bad({error})", deeper)
        return e

    def prim_array(self, op, v) -> None:
        dt, fix = self.array_dtype(op)
        after = self.fixed_array_start(op)
        e = self.check_available(op.size * op.n, f"'truncated data: {op.n} elements need {op.size * op.n} "
                                 "bytes at offset %d, have %d' % (p, L)")
        self.emit(f"{v} = _frombuffer(d, {dt}, {op.n}, p){fix}")
        self.emit(f"p = {e}")
        self.state = after

    def u8_array(self, op, v) -> None:
        e = self.check_available(op.n, f"'truncated data: need {op.n} bytes at offset %d, have %d' % (p, L)")
        self.emit(f"{v} = d[p:{e}]")
        self.emit(f"p = {e}")
        self.state = _adv(self.state, op.n)

    def prim_sequence(self, op, v) -> None:
        dt, fix = self.array_dtype(op)
        self.align(4)
        n = self.tmp()
        self.read_u32(n)
        self.state = _adv(self.state, 4)
        self.bound_check(n, op)
        self.emit(f"if {n}:")
        st = self.elements_start(op)
        e = self.check_available(f"{n} * {op.size}", "'truncated data: %d elements need %d bytes at offset "
                                 f"%d, have %d' % ({n}, {n} * {op.size}, p, L)", 1)
        self.emit(f"{v} = _frombuffer(d, {dt}, {n}, p){fix}", 1)
        self.emit(f"p = {e}", 1)
        self.emit("else:")
        self.emit(f"{v} = _empty(0, _DTN_{op.code if op.code != '?' else 'b1'})", 1)
        self.after_elements(st, op)

    def repeated(self, op, v) -> None:
        """Strings or messages, a sequence (count first, checked to fit) or a fixed array: a list."""
        is_str = op.kind in ("sseq", "sarr")
        n = self.tmp()
        minsize = 5 if is_str else max(1, _min_size(op.f.type))
        if op.kind in ("sseq", "mseq"):
            self.align(4)
            self.read_u32(n)
            self.bound_check(n, op)
            self.emit(f"if {n} * {minsize} > L - p: raise _Bad('count %d does not fit in the %d bytes left' % ({n}, L - p))")
        else:
            self.emit(f"{n} = {op.n}")
        self.emit(f"{v} = []")
        i = self.tmp()
        self.emit(f"for {i} in range({n}):")
        self.item_marker(op, i)
        if is_str:
            k, e, s = self.tmp(), self.tmp(), self.tmp()
            self.pad(None, 4, 1)
            self.read_string(k, e, s, f"{v}.append({s}.decode())", 1)
        else:
            x = self.tmp()
            self.element(f"{x}, p = {self.elem_fns(op.f.type)}(d, p, L)")
            self.emit(f"{v}.append({x})", 1)
        self.state = _UNKNOWN

    def build_objects(self, structs) -> None:
        """The decoded objects from the field variables, children first."""
        for path, t, members in structs:
            o = f"m{len(self.var)}"
            self.src.classes.setdefault(t, f"_C{len(self.src.classes)}")
            self.emit(f"{o} = _new({self.src.classes[t]})")
            for name, p in members:
                self.emit(f"{o}.{name} = {self.var[p]}")
            self.var[path] = o


def generate_source(type_name: str, what: str, trace: bool, endian: str = "<") -> _Src:
    """The encoder (what="enc") or decoder ("dec", of byte order `endian`) of `type_name`: `_root`,
    then one element function per nested type in a sequence or array, each written once."""
    src = _Src()
    names, pending = {}, []

    def element_function(t):
        """The name of t's element function, queued to be written on first use."""
        if t not in names:
            names[t] = f"_{what}_{len(names)}"
            pending.append(t)
        return names[t]

    def write(fn, t, entry, root, building=()):
        ops, structs = _layout(t, building)
        if what == "enc":
            generator = _EncoderGenerator(src, trace, element_function)
        else:
            generator = _DecoderGenerator(src, trace, element_function, endian)
        generator.function(fn, ops, structs, entry, root)

    write("_root", type_name, (8, 0), True)
    while pending:
        t = pending.pop()
        write(names[t], t, _UNKNOWN, False, (type_name,))
    return src
