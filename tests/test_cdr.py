"""The generated CDR codec (transport/cdr.py) against cyclonedds's own IdlStruct serializer:
byte-identical encoding, decoding of cyclonedds's bytes, clear errors for bad content and bad
bytes, the light message classes, and the DDS backend's publish/take path across two processes.

geometry_msgs/Pose2D and a test package covering every .msg feature our messages do not use
(all primitives, fixed arrays, bounded sequences, string and message arrays, defaults) are written
to a temporary interfaces root ($HYBRID_TEAM_INTERFACES_PATH) for this module.
"""

import json
import math
import os
import random
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hybrid_team_control.transport import cdr, create_node, idl, msg_defs, qos

MSG_DIR = Path(__file__).resolve().parents[1] / "ros_ws" / "src" / "hybrid_team_msgs" / "msg"
OUR_TYPES = sorted(f"hybrid_team_msgs/msg/{p.stem}" for p in MSG_DIR.glob("*.msg"))
COMMON = ["std_msgs/msg/Header", "rosgraph_msgs/msg/Clock", "builtin_interfaces/msg/Time",
          "geometry_msgs/msg/Pose2D"]
EXTRA = ["cdr_test_msgs/msg/Everything", "cdr_test_msgs/msg/Inner", "cdr_test_msgs/msg/Empty",
         "cdr_test_msgs/msg/HasEmpty"]
TYPES = OUR_TYPES + COMMON + EXTRA

EXTRA_MSGS = {
    "geometry_msgs/msg/Pose2D.msg": "float64 x\nfloat64 y\nfloat64 theta\n",
    "cdr_test_msgs/msg/Inner.msg": "int8 a\nstring s\nfloat64 d\nuint16[<=3] small\n",
    # no fields (like std_msgs/Empty): rosidl gives it one uint8 member
    "cdr_test_msgs/msg/Empty.msg": "# nothing\nint32 ONLY_A_CONSTANT=1\n",
    "cdr_test_msgs/msg/HasEmpty.msg": "Empty e\nEmpty[] es\nEmpty[2] pair\nuint8 tail\n",
    "cdr_test_msgs/msg/Everything.msg": """\
int32 ANSWER=42
string NAME=everything
bool flag
byte b
char c
int8 i8
uint8 u8
int16 i16
uint16 u16
int32 i32
uint32 u32
int64 i64
uint64 u64
float32 f32
float64 f64
string text
bool[] flags
int8[] i8s
uint8[] u8s
int16[] i16s
uint32[] u32s
int64[] i64s
uint64[] u64s
float32[] f32s
float64[] f64s
uint8[4] u8_fixed
int16[3] i16_fixed
float64[3] f64_fixed
float32[<=4] f32_bounded
string[] texts
string[2] text_pair
string<=8 short_text
Inner inner
Inner[] inners
Inner[2] inner_pair
Inner[<=2] inner_few
uint8 tail_u8
float64 defaulted 2.5
int32[] defaulted_list [1, -2, 3]
""",
}


@pytest.fixture(scope="module", autouse=True)
def interfaces(tmp_path_factory):
    root = tmp_path_factory.mktemp("interfaces")
    for rel, text in EXTRA_MSGS.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    old = os.environ.get("HYBRID_TEAM_INTERFACES_PATH")
    os.environ["HYBRID_TEAM_INTERFACES_PATH"] = str(root) + (os.pathsep + old if old else "")
    yield root
    if old is None:
        del os.environ["HYBRID_TEAM_INTERFACES_PATH"]
    else:
        os.environ["HYBRID_TEAM_INTERFACES_PATH"] = old


# ----------------------------------------------------------------------------------------------
# Random content from the .msg layout

_STRINGS = ["", "world", "team1/follower3", "näïve ünïcode ✓ 漢字 🚀", "a" * 300, "tab\tnew\nline"]
_FLOATS = [math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1.7976931348623157e308, -1e-300, 1.0]
_F32 = [math.nan, math.inf, -math.inf, -0.0, 3.4028234663852886e38, 1.401298464324817e-45, 0.5]
_INT_BITS = {"byte": (8, False), "char": (8, False), "int8": (8, True), "uint8": (8, False),
             "int16": (16, True), "uint16": (16, False), "int32": (32, True), "uint32": (32, False),
             "int64": (64, True), "uint64": (64, False)}


def _f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _scalar(ftype, rng):
    if ftype == "bool":
        return rng.random() < 0.5
    if ftype == "string":
        if rng.random() < 0.3:
            return "".join(chr(rng.choice([rng.randint(1, 0x7f), rng.randint(0x80, 0xd7ff),
                                           rng.randint(0xe000, 0x10ffff)])) for _ in range(rng.randint(1, 20)))
        return rng.choice(_STRINGS)
    if ftype == "float64":
        return rng.choice(_FLOATS) if rng.random() < 0.5 else rng.uniform(-1e6, 1e6)
    if ftype == "float32":
        return rng.choice(_F32) if rng.random() < 0.5 else _f32(rng.uniform(-1e6, 1e6))
    bits, signed = _INT_BITS[ftype]
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    return rng.choice([lo, hi, 0, rng.randint(lo, hi)])


def random_dict(type_name, rng, depth=0):
    """Every field set, from the .msg layout: empty and non-empty sequences, empty and non-ASCII
    strings, NaN/Inf/-0.0, the extremes of every integer type."""
    out = {}
    for f in msg_defs.load(type_name).fields:
        def one():
            return random_dict(f.type, rng, depth + 1) if not f.is_primitive else _scalar(f.type, rng)
        if not f.is_array:
            out[f.name] = one()
            continue
        if f.array_size is not None:
            n = f.array_size
        else:
            n = 0 if rng.random() < 0.25 else rng.randint(1, 7 if depth == 0 else 3)
            if f.upper_bound is not None:
                n = min(n, f.upper_bound)
        if f.type in ("uint8", "byte", "char") and f.array_size is not None:
            out[f.name] = bytes(rng.randrange(256) for _ in range(n))
        else:
            out[f.name] = [one() for _ in range(n)]
    return out


def same(a, b) -> bool:
    """Deep equality of to_dict values where NaN equals NaN."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b or (isinstance(a, (int, float)) and not isinstance(a, bool)
                                             and isinstance(b, (int, float)) and a == b)


def has_nan(d) -> bool:
    if isinstance(d, dict):
        return any(has_nan(v) for v in d.values())
    if isinstance(d, (list, tuple)):
        return any(has_nan(v) for v in d)
    return isinstance(d, float) and math.isnan(d)


def pair(type_name, d):
    """(cyclonedds IdlStruct object, light object) with the same content."""
    return idl.from_dict(type_name, d), idl.from_dict(type_name, d, cdr.message_class)


# ----------------------------------------------------------------------------------------------
# Byte-identical to cyclonedds, both ways

@pytest.mark.parametrize("type_name", TYPES)
def test_random_content_matches_cyclonedds(type_name):
    rng = random.Random(type_name)
    c, I = cdr.codec(type_name), idl.message_type(type_name)
    for k in range(40):
        d = random_dict(type_name, rng)
        ref_obj, light = pair(type_name, d)
        ref = ref_obj.serialize()
        assert c.encode(light) == ref, (k, d)
        assert c.encode(ref_obj) == ref                        # IdlStruct objects are accepted
        assert c.encode(light, pad=True) == ref.ljust((len(ref) + 3) & ~3, b"\0")   # = DataWriter.write
        got = c.decode(ref)                                   # cyclonedds's bytes
        assert type(got) is c.cls is cdr.message_class(type_name)
        assert same(idl.to_dict(got), idl.to_dict(ref_obj)), (k, d)
        assert c.encode(got) == ref                           # bit for bit, NaN payloads included
        if not has_nan(d):
            assert got == light
        assert same(idl.to_dict(I.deserialize(c.encode(light))), idl.to_dict(ref_obj))
        assert same(idl.to_dict(c.decode(c.encode(light, pad=True))), idl.to_dict(light))


def test_defaults_match_cyclonedds():
    for t in TYPES:
        assert cdr.codec(t).encode(cdr.message_class(t)()) == idl.message_type(t)().serialize(), t


def test_a_message_without_fields_is_one_uint8_as_rosidl_makes_it():
    """rosidl gives a field-less message (std_msgs/Empty) the member structure_needs_at_least_one_member:
    one byte after the CDR header; nested and in sequences it is one element each."""
    E = cdr.message_class("cdr_test_msgs/msg/Empty")
    assert [f.name for f in msg_defs.load("cdr_test_msgs/msg/Empty").fields] == [msg_defs.EMPTY_MEMBER]
    assert cdr.codec("cdr_test_msgs/msg/Empty").encode(E()) == b"\x00\x01\x00\x00\x00"
    H = cdr.message_class("cdr_test_msgs/msg/HasEmpty")
    c = cdr.codec("cdr_test_msgs/msg/HasEmpty")
    data = c.encode(H(es=[E(), E()], tail=7))
    # e (1), es: pad 3, length 2, 2 bytes, pair (2), tail (1)
    assert data[4:] == b"\x00\x00\x00\x00\x02\x00\x00\x00\x00\x00\x00\x00\x07"
    back = c.decode(data)
    assert len(back.es) == 2 and back.tail == 7


def test_header_and_alignment_rules():
    """CDR_LE with options 0 like cyclonedds; uint64/float64 8-aligned from the payload start."""
    S = cdr.message_class("hybrid_team_msgs/msg/AgentState")
    data = cdr.codec(S.__ros_type__).encode(S(run_id=9, agent_id="ab", step=7, state=[1.5]))
    assert data[:4] == b"\x00\x01\x00\x00"
    body = data[4:]
    # stamp(8) frame_id(4+1) pad(3) run_id(4) at 16, agent_id(4+3) at 20, team(2) at 28, index(2),
    # role(1) at 32, pad(7), step at 40, status(1) at 48, pad(3), the sequence length at 52, its
    # float64 8-aligned at 56
    assert body[8:13] == b"\x01\x00\x00\x00\x00" and struct.unpack_from("<I", body, 16)[0] == 9
    assert body[20:27] == b"\x03\x00\x00\x00ab\x00"
    assert struct.unpack_from("<Q", body, 40)[0] == 7 and body[48] == 0
    assert struct.unpack_from("<I", body, 52)[0] == 1 and struct.unpack_from("<d", body, 56)[0] == 1.5
    assert len(body) == 64


def test_decoded_values_and_light_classes():
    T = "hybrid_team_msgs/msg/AgentState"
    S = cdr.message_class(T)
    m = cdr.decode(T, cdr.encode(S(state=[1.0, math.nan, math.inf]), T))
    assert isinstance(m.state, np.ndarray) and m.state.dtype == np.float64 and m.state.flags.writeable
    assert np.array_equal(m.state, [1.0, math.nan, math.inf], equal_nan=True)
    assert np.asarray(m.state, dtype=np.float64) is m.state     # what runtime.messages.vec does
    assert isinstance(cdr.decode(T, cdr.encode(S(), T)).state, np.ndarray)
    # the light class: slots, keyword constructor, fresh nested defaults, constants, ==, repr
    assert (S.ROLE_LEADER, S.ROLE_FOLLOWER) == (0, 1) and S.__ros_type__ == T
    a, b = S(agent_id="x"), S(agent_id="x")
    assert a == b and a.header is not b.header and a.state is not b.state and a.header.stamp is not b.header.stamp
    assert (a.team, a.step, a.state, a.header.frame_id) == (0, 0, [], "")
    with pytest.raises(AttributeError):
        a.not_a_field = 1
    with pytest.raises(TypeError):
        S("positional")
    a.state = np.array([1.0, 2.0])
    assert a != b and S(agent_id="x", state=[1.0, 2.0]) == a                # list vs numpy compared by value
    assert "agent_id='x'" in repr(a) and repr(a).startswith("AgentState(header=Header(stamp=Time(")
    E = cdr.message_class("cdr_test_msgs/msg/Everything")
    e = E()
    assert (E.ANSWER, E.NAME, e.defaulted, e.defaulted_list, e.u8_fixed) == (42, "everything", 2.5, [1, -2, 3], bytearray(4))
    assert len(e.inner_pair) == 2 and e.inner_pair[0] is not e.inner_pair[1] and e.f64_fixed == [0.0] * 3
    got = cdr.decode(E.__ros_type__, cdr.encode(e))
    assert isinstance(got.u8_fixed, bytes) and got.flags.dtype == np.bool_ and got.i16_fixed.dtype == np.int16
    assert got == e
    import copy
    import pickle
    for clone in (copy.deepcopy(got), pickle.loads(pickle.dumps(got))):
        assert clone == got and clone is not got and clone.inner is not got.inner
    # to_dict / from_dict work on them
    d = idl.to_dict(got)
    json.dumps({k: v for k, v in d.items() if k != "u8_fixed"})
    assert idl.from_dict(E.__ros_type__, d, cdr.message_class) == e


def test_other_inputs_encode_like_lists():
    import array
    T = "hybrid_team_msgs/msg/AgentCommand"
    C = cdr.message_class(T)
    ref = cdr.encode(C(torque=[1.0, 2.0, -3.0]))
    for v in ([1, 2, -3], (1.0, 2.0, -3.0), np.array([1.0, 2.0, -3.0]), np.array([1, 2, -3]),
              np.array([1.0, 2.0, -3.0], dtype=np.float32), np.array([1.0, 2.0, -3.0], dtype=">f8"),
              np.array([[1.0, 9.0], [2.0, 9.0], [-3.0, 9.0]])[:, 0], array.array("d", [1.0, 2.0, -3.0]),
              [np.float64(1.0), 2, np.int32(-3)]):
        assert cdr.encode(C(torque=v)) == ref, v
    assert cdr.encode(C(torque=[0.0] * 2000)) == idl.message_type(T)(torque=[0.0] * 2000).serialize()
    E = cdr.message_class("cdr_test_msgs/msg/Everything")
    ref = cdr.encode(E(u8s=[1, 2, 255], u8_fixed=b"abcd"))
    assert cdr.encode(E(u8s=b"\x01\x02\xff", u8_fixed=bytearray(b"abcd"))) == ref
    assert cdr.encode(E(u8s=np.array([1, 2, 255], np.uint8), u8_fixed=[97, 98, 99, 100])) == ref
    assert cdr.encode(E(b=b"\x07")) == cdr.encode(E(b=7))      # rosidl's byte is a bytes of length 1


def test_big_endian_cdr_decodes():
    """CDR_BE (00 00) from a big-endian writer decodes to the same message."""
    T = "cdr_test_msgs/msg/Inner"
    I = idl.message_type(T)
    from cyclonedds.idl._support import Endianness
    ref = I(a=-5, s="héllo", d=math.pi, small=[1, 65535])
    be = ref.serialize(endianness=Endianness.Big)
    assert be[:2] == b"\x00\x00"
    got = cdr.decode(T, be)
    assert (got.a, got.s, got.d, got.small.tolist()) == (-5, "héllo", math.pi, [1, 65535])
    with pytest.raises(ValueError, match=r"Inner\.s: "):
        cdr.decode(T, be[:12])


# ----------------------------------------------------------------------------------------------
# Bad content

S_T, R_T, E_T = "hybrid_team_msgs/msg/AgentState", "hybrid_team_msgs/msg/FormationReference", "cdr_test_msgs/msg/Everything"


def M(type_name, **kw):
    return cdr.message_class(type_name)(**kw)


def Off(**kw):
    return M("hybrid_team_msgs/msg/AgentOffset", **kw)


def Inner(**kw):
    return M("cdr_test_msgs/msg/Inner", **kw)


BAD = [  # (message builder, field, error text)
    (lambda: M(S_T, state="abc"), "state", "expected a sequence of float64, got str"),
    (lambda: M(S_T, state=b"abcdefgh"), "state", "expected a sequence of float64"),
    (lambda: M(S_T, state=[1.0, "2.0"]), "state[1]", r"expected a number \(float64\), got str"),
    (lambda: M(S_T, state=np.array([[1.0, 2.0]])), "state", "1-D"),
    (lambda: M(S_T, state=3.0), "state", "expected a sequence of float64, got float"),
    (lambda: M(S_T, team=70000), "team", r"70000 out of uint16 range \[0, 65535\]"),
    (lambda: M(S_T, role=-1), "role", "out of uint8 range"),
    (lambda: M(S_T, step=2 ** 64), "step", "out of uint64 range"),
    (lambda: M(S_T, step=1.5), "step", r"expected an integer \(uint64\), got float"),
    (lambda: M(S_T, header={"stamp": {"sec": 1}}), "header", "expected a message with field 'stamp', got dict"),
    (lambda: M(S_T, header=M("std_msgs/msg/Header", stamp=M("builtin_interfaces/msg/Time", sec=2 ** 31))),
     "header.stamp.sec", "out of int32 range"),
    (lambda: M(S_T, agent_id=None), "agent_id", "expected a str, got NoneType"),
    (lambda: M(S_T, agent_id="a\0b"), "agent_id", "NUL"),
    (lambda: M(S_T, agent_id="\udc80"), "agent_id", "UTF-8"),
    (lambda: M(R_T, offsets=[Off(agent_id="a", offset=[1.0]), Off(agent_id="b", offset=["x"])]),
     "offsets[1].offset[0]", "expected a number"),
    (lambda: M(R_T, offsets=[Off(), {"agent_id": "c"}]), "offsets[1]", "expected a message with field 'agent_id', got dict"),
    (lambda: M(R_T, offsets="abc"), "offsets", "expected a sequence of hybrid_team_msgs/msg/AgentOffset"),
    (lambda: M(E_T, f64_fixed=[1.0, 2.0]), "f64_fixed", "expected exactly 3 elements, got 2"),
    (lambda: M(E_T, i16_fixed=[1, 2, 40000]), "i16_fixed[2]", "out of int16 range"),
    (lambda: M(E_T, u8_fixed=b"abc"), "u8_fixed", "expected exactly 4"),
    (lambda: M(E_T, u8_fixed=[1, 2, 3, 256]), "u8_fixed[3]", "out of uint8 range"),
    (lambda: M(E_T, f32_bounded=[0.0] * 5), "f32_bounded", "5 elements exceed the bound 4"),
    (lambda: M(E_T, inner_few=[Inner(), Inner(), Inner()]), "inner_few", "3 elements exceed the bound 2"),
    (lambda: M(E_T, inner=Inner(small=[1, 2, 3, 4])), "inner.small", "exceed the bound 3"),
    (lambda: M(E_T, inners=[Inner(), Inner(d="x")]), "inners[1].d", "expected a number"),
    (lambda: M(E_T, inner_pair=[Inner()]), "inner_pair", "expected exactly 2 elements, got 1"),
    (lambda: M(E_T, f32=1e39), "f32", "out of float32 range"),
    (lambda: M(E_T, flag="yes"), "flag", "expected a bool"),
    (lambda: M(E_T, flags=[True, 2]), "flags[1]", "expected a bool"),
    (lambda: M(E_T, texts=["ok", 3]), "texts[1]", "expected a str, got int"),
    (lambda: M(E_T, text_pair=["a"]), "text_pair", "expected exactly 2"),
    (lambda: M(E_T, i64=-2 ** 63 - 1), "i64", "out of int64 range"),
]


@pytest.mark.parametrize("make, field, message", BAD, ids=[f for _, f, _ in BAD])
def test_bad_content_names_type_and_field(make, field, message):
    msg = make()
    type_name = msg.__ros_type__
    short = type_name.split("/")[-1]
    with pytest.raises(cdr.CdrError, match=rf"^{short}\.{re.escape(field)}: .*{message}") as e:
        cdr.codec(type_name).encode(msg)
    assert isinstance(e.value, ValueError) and e.value.field == field and e.value.type_name == type_name


def test_nan_inf_are_legal_and_wrong_message_type_is_a_type_error():
    S = cdr.message_class(S_T)
    data = cdr.encode(S(state=[math.nan, math.inf, -math.inf, -0.0]))
    got = cdr.decode(S_T, data).state
    assert math.isnan(got[0]) and got[1] == math.inf and got[2] == -math.inf and math.copysign(1, got[3]) == -1
    with pytest.raises(TypeError, match="cannot encode a hybrid_team_msgs/msg/AgentCommand"):
        cdr.codec(S_T).encode(cdr.message_class("hybrid_team_msgs/msg/AgentCommand")())
    with pytest.raises(cdr.CdrError, match="^AgentState: expected a message with field 'header', got dict"):
        cdr.codec(S_T).encode({"header": {}})


# ----------------------------------------------------------------------------------------------
# Bad bytes

@pytest.mark.parametrize("type_name", TYPES)
def test_truncated_bytes_raise_value_error(type_name):
    rng = random.Random("trunc" + type_name)
    c = cdr.codec(type_name)
    short = type_name.split("/")[-1]
    for _ in range(3):
        data = c.encode(idl.from_dict(type_name, random_dict(type_name, rng), cdr.message_class))
        for k in range(len(data)):                 # serialize() has no padding: every prefix is short
            with pytest.raises(cdr.CdrError, match=rf"^{short}[.:]"):
                c.decode(data[:k])


def test_garbage_bytes_never_crash_or_half_decode():
    rng = random.Random(7)
    for type_name in TYPES:
        c = cdr.codec(type_name)
        base = c.encode(idl.from_dict(type_name, random_dict(type_name, rng), cdr.message_class), pad=True)
        for i in range(300):
            if i % 3 == 0:
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(40)))
            else:
                data = bytearray(base)
                for _ in range(rng.randint(1, 4)):
                    data[rng.randrange(len(data))] = rng.randrange(256)
                data = bytes(data)
            try:
                m = c.decode(memoryview(data) if i % 2 else data)
            except ValueError:
                continue
            assert type(m) is c.cls
            c.encode(m)                             # a complete, valid message
    with pytest.raises(cdr.CdrError, match="unsupported encapsulation 0007"):
        cdr.decode(S_T, b"\x00\x07\x00\x00" + bytes(60))    # XCDR2
    with pytest.raises(cdr.CdrError, match="too short"):
        cdr.decode(S_T, b"\x00\x01")
    with pytest.raises(TypeError):
        cdr.decode(S_T, 12)
    c = cdr.codec(R_T)
    data = bytearray(c.encode(cdr.message_class(R_T)()))
    data[-4:] = struct.pack("<I", 0xFFFFFFFF)                   # absurd sequence count
    with pytest.raises(cdr.CdrError, match="^FormationReference.offsets: count 4294967295 does not fit"):
        c.decode(bytes(data))
    bad_utf8 = cdr.encode(cdr.message_class(S_T)(agent_id="abc")).replace(b"abc", b"\xffbc")
    with pytest.raises(cdr.CdrError, match=r"^AgentState\.agent_id: not valid UTF-8"):
        cdr.decode(S_T, bad_utf8)


# ----------------------------------------------------------------------------------------------
# Through the DDS backend

CHILD = r"""
import json, sys
from hybrid_team_control.transport import cdr, create_node, qos
types, n = sys.argv[1].split(","), int(sys.argv[2])
node = create_node("cdr_child", args=[])
got = {t: [] for t in types}
deep = qos.QosProfile(depth=200)
subs = [node.create_subscription(t, "/cdr_test/" + t.split("/")[-1], got[t].append, deep) for t in types]
ok = node.wait_for(lambda: all(len(v) >= n for v in got.values()), 30)
for t in types:
    for m in got[t]:
        print(json.dumps({"type": t, "light": type(m) is node.message_type(t), "hex": cdr.codec(t).encode(m).hex()}))
print(json.dumps({"done": ok, "decode_errors": sum(s.decode_errors for s in subs)}), flush=True)
node.destroy()
"""


def test_two_processes_exchange_every_type(domain):
    n = 12
    child = subprocess.Popen([sys.executable, "-c", CHILD, ",".join(TYPES), str(n)], env=dict(os.environ),
                             text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    node = create_node("cdr_parent", args=[])
    try:
        deep = qos.QosProfile(depth=200)
        pubs = {t: node.create_publisher(t, "/cdr_test/" + t.split("/")[-1], deep) for t in TYPES}
        assert node.wait_for(lambda: all(p.matched_count() for p in pubs.values()), 20), child.stderr
        rng, sent = random.Random(11), {t: [] for t in TYPES}
        for i in range(n):
            for t, p in pubs.items():
                d = random_dict(t, rng)
                obj = idl.from_dict(t, d, node.message_type if i % 3 else None)   # IdlStruct too
                p.publish(obj)
                sent[t].append(d)
        out, err = child.communicate(timeout=40)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
        node.destroy()
    lines = [json.loads(x) for x in out.splitlines()]
    assert child.returncode == 0 and lines and lines[-1] == {"done": True, "decode_errors": 0}, err
    for t in TYPES:
        got = [x for x in lines[:-1] if x.get("type") == t]
        assert len(got) == n and all(x["light"] for x in got), t
        c = cdr.codec(t)
        for x, d in zip(got, sent[t]):
            want = idl.message_type(t).serialize(idl.from_dict(t, d))
            assert bytes.fromhex(x["hex"]) == want, t                 # delivered equal (bitwise)
            assert same(idl.to_dict(c.decode(want)), idl.to_dict(idl.from_dict(t, d))), t


def test_undecodable_sample_is_dropped_and_counted(domain, capfd):
    node = create_node("cdr_drop", args=[])
    try:
        got = []
        sub = node.create_subscription(S_T, "/cdr_test/drop", got.append, qos.QosProfile(depth=20))
        pub = node.create_publisher(S_T, "/cdr_test/drop", qos.QosProfile(depth=20))
        assert node.wait_for(lambda: pub.matched_count() and sub.matched_count(), 5)
        S = node.message_type(S_T)
        from cyclonedds._clayer import ddspy_write
        good = cdr.encode(S(agent_id="abc", step=1), pad=True)
        assert ddspy_write(pub._writer._ref, good.replace(b"abc", b"\xffbc")) == 0   # valid CDR, bad UTF-8
        pub.publish(S(agent_id="abc", step=2, state=[1.0]))
        assert node.wait_for(lambda: got and sub.decode_errors, 5)
        assert [m.step for m in got] == [2] and sub.decode_errors == 1
        assert "agent_id: not valid UTF-8" in sub.last_decode_error
        assert "dropped a sample that does not decode (1 so far)" in capfd.readouterr().err
        with pytest.raises(cdr.CdrError, match="AgentState.team"):
            pub.publish(S(team=-1))
        with pytest.raises(TypeError):
            pub.publish(node.message_type("hybrid_team_msgs/msg/AgentCommand")())
        pub.publish(idl.message_type(S_T)(step=3), timestamp=time.time_ns() - 5_000_000_000)
        assert node.wait_for(lambda: len(got) == 2, 5) and got[1].step == 3
    finally:
        node.destroy()


# ----------------------------------------------------------------------------------------------
# Against rosidl's own C type support (the rclpy backend puts our codec's bytes on the wire)

ROSIDL_TYPES = OUR_TYPES + COMMON[:3]          # those with a rosidl package in this environment


@pytest.mark.parametrize("t", ROSIDL_TYPES)
def test_codec_bytes_are_rosidl_bytes_both_ways(t):
    """rclpy.serialization (rosidl_typesupport_c + Fast CDR, what rmw_fastrtps_cpp puts on the
    wire) reads our bytes into the same message, and our decoder reads its bytes (the bytes
    themselves are not compared: Fast CDR leaves alignment padding uninitialized and its buffer
    may end in unused bytes)."""
    from rclpy.serialization import deserialize_message, serialize_message
    rosidl_cls = idl.rosidl_message_type(t)
    c, rng = cdr.codec(t), random.Random(hash(t) & 0xFFFF)
    for _ in range(20):
        d = random_dict(t, rng)
        ours = c.encode(idl.from_dict(t, d, cdr.message_class))
        theirs = serialize_message(idl.from_dict(t, d, idl.rosidl_message_type))
        assert same(idl.to_dict(deserialize_message(ours, rosidl_cls)), d), t
        assert same(idl.to_dict(c.decode(theirs)), d), t
