"""Tests of swarm_runtime.protocol: the key layout of a run and the wire messages.

Every message type must survive ``decode(m.encode())`` field by field, with float64
vectors and scalars compared bit for bit (-0.0, inf, NaN payloads, subnormals), and its
encoding must be deterministic and independent of dict insertion order. ``decode`` must
raise ProtocolError, and nothing else, on anything that is not a message of the protocol:
arbitrary bytes, truncations, bit flips, foreign headers, trailing bytes and lengths
declared far beyond what the bytes hold (the caps must fire before any allocation). An
encoder must refuse, with ValueError, what the decoder would reject.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import time
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_runtime import protocol
from swarm_runtime.protocol import (
    FaultCommand, FaultEvent, Membership, Recorded,
    HEADER, MAGIC, MAX_DIM, MAX_ENTRIES, MAX_TEXT, VERSION, WORLD,
    AgentReport, ControlMessage, Diagnostics, Hold, Keys, NeighbourMessage, Observation,
    ProtocolError, Stop, decode,
)

INT32_MIN, INT32_MAX = -2**31, 2**31 - 1
UINT32_MAX = 2**32 - 1
UINT64_MAX = 2**64 - 1


def bits_of(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def float_of(bits: int) -> float:
    return struct.unpack("<d", struct.pack("<Q", bits))[0]


# --- strategies --------------------------------------------------------------------

SPECIAL_BITS = [
    bits_of(0.0), bits_of(-0.0), bits_of(math.inf), bits_of(-math.inf),
    0x7FF8000000000000,        # the quiet NaN
    0xFFF8000000000000,        # negative quiet NaN
    0x7FF8000000000123,        # quiet NaN with a payload
    0x7FF0000000000001,        # signalling NaN
    0x0000000000000001,        # smallest subnormal
    0x800FFFFFFFFFFFFF,        # largest negative subnormal
    bits_of(2.2250738585072014e-308),  # smallest normal
    bits_of(1.7976931348623157e308),
]
float_bits = st.one_of(
    st.sampled_from(SPECIAL_BITS),
    st.integers(0, UINT64_MAX),
    st.floats(width=64).map(bits_of),
)
# Arrays are built from raw bits so that NaN payloads are exactly what we chose.
vectors = st.lists(float_bits, max_size=8).map(
    lambda bits: np.array(bits, dtype=np.uint64).view(np.float64))
scalars = float_bits.map(float_of)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
ids = st.integers(INT32_MIN, INT32_MAX)
ticks = st.integers(0, UINT32_MAX)
u64 = st.integers(0, UINT64_MAX)
vec_maps = st.dictionaries(ids, vectors, max_size=6)
pair_maps = st.dictionaries(st.tuples(ids, ids), vectors, max_size=6)
# Unicode text (hypothesis never draws lone surrogates, which UTF-8 cannot carry);
# 64 code points are at most 256 bytes, well under MAX_TEXT.
reasons = st.text(max_size=64)

observations = st.builds(Observation, agent=ids, tick=ticks, t=finite, own=vectors,
                         sensed=vec_maps)
neighbour_messages = st.builds(NeighbourMessage, sender=ids, tick=ticks, estimates=vec_maps,
                               relayed=vec_maps, terms=vec_maps)
holds = st.builds(Hold, own_start=vec_maps, own_end=vec_maps, mate_estimates=pair_maps,
                  sampled=vec_maps)
diagnostics = st.builds(Diagnostics, estimates=vec_maps, xi=vec_maps, rho_bar=scalars,
                        Gamma_bar=scalars, e_task=scalars,
                        ages=st.dictionaries(ids, st.integers(-2**31, 2**31 - 1), max_size=4))
control_messages = st.builds(ControlMessage, sender=ids, tick=ticks, u=vectors, hold=holds,
                             diagnostics=diagnostics)
stops = st.builds(Stop, tick=ticks, reason=reasons, ok=st.booleans())
reports = st.builds(AgentReport, sender=ids, tick=ticks,
                    received=st.dictionaries(ids, u64, max_size=6), rejected=u64,
                    timing=st.fixed_dictionaries({p: scalars for p in AgentReport.PHASES}))

STRATEGIES = {
    "Observation": observations,
    "NeighbourMessage": neighbour_messages,
    "ControlMessage": control_messages,
    "Stop": stops,
    "AgentReport": reports,
    "FaultEvent": st.builds(FaultEvent, tick=ticks, phase=st.sampled_from(["start", "heal"]),
                            description=reasons, record=reasons),
    "Membership": st.builds(Membership, tick=ticks,
                            down=st.dictionaries(ids, st.integers(0, 2**64 - 1), max_size=16),
                            back=st.dictionaries(ids, st.integers(0, 2**64 - 1), max_size=16),
                            reason=reasons),
    "FaultCommand": st.builds(FaultCommand, tick=ticks, record=reasons),
}
any_message = st.one_of(*STRATEGIES.values())
KNOWN_TYPES = (Observation, NeighbourMessage, ControlMessage, Stop, AgentReport, FaultEvent,
               FaultCommand, Membership, Recorded)


def vec(*values) -> np.ndarray:
    return np.array(values, dtype=np.float64)


# One hand-written message of each type, small enough to flip every bit of.
EXAMPLES = {
    "Observation": Observation(3, 17, 0.25, vec(1.0, -0.0), {2: vec(0.5, 1.5), 7: vec()}),
    "NeighbourMessage": NeighbourMessage(
        -5, 4_000_000_000, {1: vec(1.0), 9: vec(math.nan, math.inf)}, {2: vec(2.0)},
        {4: vec(-1.0, 5e-324)}),
    "ControlMessage": ControlMessage(
        2, 9, vec(0.1, -0.2),
        Hold({1: vec(1.0)}, {1: vec(2.0)}, {(3, 1): vec(0.5), (2, 1): vec()}, {6: vec(3.0)}),
        Diagnostics({1: vec(1.1)}, {1: vec(-0.3)}, 0.5, 1.25, -2.0, {3: 0, 4: -1})),
    "Stop": Stop(120, "horizon — done ✓", True),
    "AgentReport": AgentReport(8, 120, {0: 121, 3: 120}, 2,
                               {"wait_world": 0.5, "wait_neighbours": 0.25, "compute": 1e-3,
                                "cpu_process": 2.5, "cpu_main_thread": 1.5}),
    "FaultEvent": FaultEvent(250, "start", "drop on 5<->9 from 2.5 s to 3.5 s", '{"kind": "drop"}'),
    "Membership": Membership(230, {7: 229}, {12: 232}, "agent 12 rejoins at tick 232"),
    "FaultCommand": FaultCommand(62, '{"kind": "drop", "source": 5, "target": 9}'),
    "Recorded": Recorded(415),
}
EXAMPLE_IDS = list(EXAMPLES)


# --- comparison --------------------------------------------------------------------

def assert_same(expected, actual, path: str = "message") -> None:
    """Equality field by field; floats and float arrays bit for bit; dict keys as given."""
    if dataclasses.is_dataclass(expected):
        assert type(actual) is type(expected), f"{path}: {type(actual)} != {type(expected)}"
        for f in dataclasses.fields(expected):
            assert_same(getattr(expected, f.name), getattr(actual, f.name), f"{path}.{f.name}")
    elif isinstance(expected, np.ndarray):
        assert isinstance(actual, np.ndarray), f"{path}: {type(actual)} is not an array"
        assert actual.dtype == np.float64, f"{path}: dtype {actual.dtype}"
        assert actual.shape == expected.shape, f"{path}: shape {actual.shape} != {expected.shape}"
        assert np.array_equal(actual.view(np.uint64), expected.view(np.uint64)), \
            f"{path}: bits differ: {actual!r} != {expected!r}"
    elif isinstance(expected, dict):
        assert isinstance(actual, dict), f"{path}: {type(actual)} is not a dict"
        # repr() tells int from np.int32 and (a, b) from [a, b]: keys must come back as given.
        assert sorted(map(repr, actual)) == sorted(map(repr, expected)), \
            f"{path}: keys {sorted(actual)} != {sorted(expected)}"
        for key in expected:
            assert_same(expected[key], actual[key], f"{path}[{key!r}]")
    elif isinstance(expected, bool):
        assert actual is expected, f"{path}: {actual!r} is not {expected!r}"
    elif isinstance(expected, float):
        assert type(actual) is float, f"{path}: {type(actual)} is not float"
        assert bits_of(actual) == bits_of(expected), f"{path}: {actual!r} != {expected!r} (bits)"
    elif isinstance(expected, (int, str)):
        assert type(actual) is type(expected) and actual == expected, \
            f"{path}: {actual!r} != {expected!r}"
    else:
        raise AssertionError(f"{path}: no comparison for {type(expected)}")


def assert_round_trip(m) -> None:
    data = m.encode()
    assert isinstance(data, bytes)
    back = decode(data)
    assert type(back) is type(m)
    assert back.sender == m.sender
    assert_same(m, back)


def header(kind: int, sender: int = 1, tick: int = 0, magic: bytes = MAGIC,
           version: int = VERSION) -> bytes:
    return HEADER.pack(magic, version, kind, sender, tick)


def decode_or_protocol_error(data: bytes):
    """decode(data), or None if it raised ProtocolError; any other exception propagates."""
    try:
        message = decode(data)
    except ProtocolError:
        return None
    assert isinstance(message, KNOWN_TYPES), f"decoded to an unknown {type(message)}"
    return message


# --- 1. round trip -----------------------------------------------------------------

@pytest.mark.parametrize("kind", list(STRATEGIES))
@given(data=st.data())
def test_every_message_type_round_trips_bit_for_bit(kind, data):
    assert_round_trip(data.draw(STRATEGIES[kind], label=kind))


@pytest.mark.parametrize("kind", EXAMPLE_IDS)
def test_hand_written_examples_round_trip(kind):
    assert_round_trip(EXAMPLES[kind])


def test_world_messages_carry_the_world_as_sender():
    for m in (EXAMPLES["Observation"], EXAMPLES["Stop"]):
        assert m.sender == WORLD == 0
        _, _, _, sender, _ = HEADER.unpack_from(m.encode())
        assert sender == WORLD
        assert decode(m.encode()).sender == WORLD


def test_control_message_without_diagnostics_decodes_with_empty_diagnostics():
    m = dataclasses.replace(EXAMPLES["ControlMessage"], diagnostics=None)
    back = decode(m.encode())
    assert isinstance(back.diagnostics, Diagnostics)
    assert back.diagnostics.estimates == {} and back.diagnostics.xi == {}
    for name in ("rho_bar", "Gamma_bar", "e_task"):
        assert math.isnan(getattr(back.diagnostics, name)), name
    assert_same(m.hold, back.hold)
    assert_same(m.u, back.u)
    # Absent diagnostics and default ones are the same bytes on the wire.
    empty = dataclasses.replace(m, diagnostics=Diagnostics({}, {}))
    assert m.encode() == empty.encode()


def test_control_message_diagnostic_scalars_of_none_travel_as_nan():
    m = dataclasses.replace(EXAMPLES["ControlMessage"],
                            diagnostics=Diagnostics({}, {}, None, 2.0, None))
    d = decode(m.encode()).diagnostics
    assert math.isnan(d.rho_bar) and d.Gamma_bar == 2.0 and math.isnan(d.e_task)


def test_agent_report_timing_defaults_to_zero_for_missing_phases():
    m = AgentReport(4, 10, {}, 0, {"compute": 1.5})
    assert decode(m.encode()).timing == {"wait_world": 0.0, "wait_neighbours": 0.0,
                                         "compute": 1.5, "cpu_process": 0.0,
                                         "cpu_main_thread": 0.0}


def test_vectors_and_maps_at_the_caps_round_trip():
    full = vec(*range(MAX_DIM))
    assert_round_trip(Observation(1, 0, 0.0, full, {i: full for i in range(8)}))
    assert_round_trip(NeighbourMessage(1, 0, {i: vec() for i in range(MAX_ENTRIES)}, {}, {}))
    assert_round_trip(Stop(0, "x" * MAX_TEXT, False))


# --- 2. deterministic encoding -------------------------------------------------------

def _reordered(m, rng):
    """The same message with every dict (at any depth) rebuilt in a shuffled key order."""
    def shuffle(d: dict) -> dict:
        keys = list(d)
        order = rng.permutation(len(keys)) if keys else []
        return {keys[k]: d[keys[k]] for k in order}

    def walk(value):
        if dataclasses.is_dataclass(value):
            return dataclasses.replace(value, **{
                f.name: walk(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.init})
        if isinstance(value, dict):
            return shuffle({k: walk(v) for k, v in value.items()})
        if isinstance(value, np.ndarray):
            return value.copy()
        return value
    return walk(m)


@given(m=any_message, seed=st.integers(0, 2**32 - 1))
def test_encoding_is_deterministic_and_ignores_dict_order(m, seed):
    data = m.encode()
    assert m.encode() == data
    assert _reordered(m, np.random.default_rng(seed)).encode() == data
    # The encoding is canonical: what decodes re-encodes to the same bytes.
    assert decode(data).encode() == data


def test_reversed_insertion_order_gives_the_same_bytes():
    a = NeighbourMessage(1, 2, {1: vec(1.0), 2: vec(2.0), 3: vec(3.0)}, {}, {-4: vec(), 4: vec()})
    b = NeighbourMessage(1, 2, {3: vec(3.0), 2: vec(2.0), 1: vec(1.0)}, {}, {4: vec(), -4: vec()})
    assert list(a.estimates) != list(b.estimates)
    assert a.encode() == b.encode()
    h = EXAMPLES["ControlMessage"].hold
    flipped = Hold(h.own_start, h.own_end, dict(reversed(list(h.mate_estimates.items()))),
                   h.sampled)
    assert list(flipped.mate_estimates) != list(h.mate_estimates)
    assert (dataclasses.replace(EXAMPLES["ControlMessage"], hold=flipped).encode()
            == EXAMPLES["ControlMessage"].encode())


# --- 3. garbage ----------------------------------------------------------------------

@settings(suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=512))
def test_arbitrary_bytes_raise_protocol_error_or_decode(data):
    decode_or_protocol_error(data)


@pytest.mark.parametrize("kind", sorted({c.KIND for c in KNOWN_TYPES}))
@given(sender=ids, tick=ticks, body=st.binary(max_size=256))
def test_valid_header_with_garbage_body_reaches_every_decoder_safely(kind, sender, tick, body):
    decode_or_protocol_error(header(kind, sender, tick) + body)


@given(m=any_message, data=st.data())
def test_random_prefix_of_a_random_message_is_rejected(m, data):
    encoded = m.encode()
    cut = data.draw(st.integers(0, len(encoded) - 1), label="cut")
    with pytest.raises(ProtocolError):
        decode(encoded[:cut])


@pytest.mark.parametrize("kind", EXAMPLE_IDS)
def test_every_truncation_is_rejected(kind):
    encoded = EXAMPLES[kind].encode()
    for cut in range(len(encoded)):
        with pytest.raises(ProtocolError):
            decode(encoded[:cut])


@pytest.mark.parametrize("kind", EXAMPLE_IDS)
def test_every_single_bit_flip_is_rejected_or_decodes_to_a_known_type(kind):
    encoded = EXAMPLES[kind].encode()
    rejected = 0
    for byte in range(len(encoded)):
        for bit in range(8):
            flipped = bytearray(encoded)
            flipped[byte] ^= 1 << bit
            if decode_or_protocol_error(bytes(flipped)) is None:
                rejected += 1
    # Flips in the magic and the version are always caught (2 + 1 bytes).
    assert rejected >= 3 * 8


@given(m=any_message, data=st.data())
def test_random_bit_flip_of_a_random_message_never_crashes(m, data):
    encoded = bytearray(m.encode())
    position = data.draw(st.integers(0, 8 * len(encoded) - 1), label="bit")
    encoded[position // 8] ^= 1 << (position % 8)
    decode_or_protocol_error(bytes(encoded))


@pytest.mark.parametrize("kind", EXAMPLE_IDS)
def test_trailing_bytes_are_rejected(kind):
    encoded = EXAMPLES[kind].encode()
    for extra in (b"\x00", b"\xff" * 7, encoded):
        with pytest.raises(ProtocolError, match="trailing"):
            decode(encoded + extra)


@pytest.mark.parametrize("kind", [0, 10, 128, 255])
def test_unknown_message_type_is_rejected(kind):
    body = EXAMPLES["Stop"].encode()[HEADER.size:]
    with pytest.raises(ProtocolError, match="unknown message type"):
        decode(header(kind) + body)


@pytest.mark.parametrize("version", [0, VERSION + 1, 255])
def test_wrong_version_is_rejected(version):
    body = EXAMPLES["Stop"].encode()[HEADER.size:]
    with pytest.raises(ProtocolError, match="version"):
        decode(header(protocol.STOP, WORLD, version=version) + body)


@pytest.mark.parametrize("magic", [b"XX", b"sw", b"WS", b"\x00\x00"])
def test_wrong_magic_is_rejected(magic):
    body = EXAMPLES["Stop"].encode()[HEADER.size:]
    with pytest.raises(ProtocolError, match="not a swarm message"):
        decode(header(protocol.STOP, WORLD, magic=magic) + body)


def test_header_alone_and_empty_input_are_rejected():
    with pytest.raises(ProtocolError):
        decode(b"")
    for kind in (c.KIND for c in KNOWN_TYPES if c is not Recorded):
        with pytest.raises(ProtocolError, match="truncated"):
            decode(header(kind))
    # Recorded is a header alone, and only the recorder sends it.
    assert decode(header(protocol.RECORDED, protocol.RECORDER, 7)) == Recorded(7)
    with pytest.raises(ProtocolError, match="must come from the recorder"):
        decode(header(protocol.RECORDED, WORLD, 7))


# Messages that declare far more than they hold. Each is built with struct by hand.
OBS_PREFIX = header(protocol.OBSERVATION, WORLD) + struct.pack("<id", 1, 0.0)
CTRL_PREFIX = header(protocol.CONTROL) + struct.pack("<B", 0) + struct.pack("<HHH", 0, 0, 0)
HUGE = {
    "vec_map count 65535": header(protocol.NEIGHBOUR) + struct.pack("<H", 0xFFFF),
    "vec_map count cap+1": header(protocol.NEIGHBOUR) + struct.pack("<H", MAX_ENTRIES + 1),
    "nested vec_map count": header(protocol.NEIGHBOUR) + struct.pack("<HH", 0, 0xFFFF),
    "pair_map count 65535": CTRL_PREFIX + struct.pack("<H", 0xFFFF),
    "count_map count 65535": header(protocol.REPORT) + struct.pack("<H", 0xFFFF),
    "vector length 255": OBS_PREFIX + struct.pack("<B", 0xFF),
    "vector length cap+1": OBS_PREFIX + struct.pack("<B", MAX_DIM + 1),
    "map entry vector length 255": (header(protocol.NEIGHBOUR)
                                    + struct.pack("<HiB", 1, 7, 0xFF)),
    "text length 65535": header(protocol.STOP, WORLD) + struct.pack("<BH", 1, 0xFFFF),
    "text length cap+1": header(protocol.STOP, WORLD) + struct.pack("<BH", 1, MAX_TEXT + 1),
}
# Lengths within the caps but beyond the bytes: rejected as truncated.
SHORT = {
    "vec_map count at cap": header(protocol.NEIGHBOUR) + struct.pack("<H", MAX_ENTRIES),
    "vector length at cap": OBS_PREFIX + struct.pack("<B", MAX_DIM),
    "text length at cap": header(protocol.STOP, WORLD) + struct.pack("<BH", 1, MAX_TEXT),
    "count_map count at cap": header(protocol.REPORT) + struct.pack("<H", MAX_ENTRIES),
}


@pytest.mark.parametrize("name", list(HUGE))
def test_lengths_beyond_the_caps_are_rejected(name):
    with pytest.raises(ProtocolError, match="exceeds"):
        decode(HUGE[name] + b"\x00" * 8)


@pytest.mark.parametrize("name", list(SHORT))
def test_lengths_within_the_caps_but_beyond_the_bytes_are_rejected(name):
    with pytest.raises(ProtocolError, match="truncated"):
        decode(SHORT[name] + b"\x00" * 8)


@pytest.mark.parametrize("table,name", [("HUGE", n) for n in HUGE] + [("SHORT", n) for n in SHORT])
def test_declared_lengths_are_not_allocated(table, name):
    data = {"HUGE": HUGE, "SHORT": SHORT}[table][name] + b"\x00" * 8
    tracemalloc.start()
    try:
        started = time.perf_counter()
        with pytest.raises(ProtocolError):
            decode(data)
        elapsed = time.perf_counter() - started
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # A decoder that trusted the length would loop 65535 times or allocate megabytes.
    assert elapsed < 0.5, f"{elapsed:.3f} s"
    assert peak < 64 * 1024, f"peak allocation {peak} bytes for a {len(data)}-byte message"


def test_twenty_byte_message_declaring_65535_entries_returns_promptly():
    data = (header(protocol.NEIGHBOUR) + struct.pack("<H", 0xFFFF)).ljust(20, b"\x00")
    assert len(data) == 20
    started = time.perf_counter()
    with pytest.raises(ProtocolError, match="exceeds"):
        decode(data)
    assert time.perf_counter() - started < 0.1


def test_invalid_utf8_text_is_rejected():
    body = struct.pack("<BH", 1, 2) + b"\xc3\x28"
    with pytest.raises(ProtocolError, match="UTF-8"):
        decode(header(protocol.STOP, WORLD) + body)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_observation_with_non_finite_time_is_rejected(value):
    data = header(protocol.OBSERVATION, WORLD) + struct.pack("<idBH", 1, value, 0, 0)
    with pytest.raises(ProtocolError, match="not finite"):
        decode(data)


# --- 3b. strict decoding: what the decoder accepts but should not understand ---------

@pytest.mark.parametrize("kind,body", [
    ("vec_map", struct.pack("<H", 2) + struct.pack("<iBd", 5, 1, 1.0)
     + struct.pack("<iBd", 5, 1, 2.0) + struct.pack("<HH", 0, 0)),
    ("count_map", struct.pack("<H", 2) + struct.pack("<iQ", 3, 10) + struct.pack("<iQ", 3, 20)
     + struct.pack("<Q", 0) + struct.pack("<ddd", 0, 0, 0)),
], ids=["vec_map", "count_map"])
def test_map_with_a_duplicate_key_is_rejected(kind, body):
    # The map declares two entries and holds one key twice: the decoder keeps the last
    # and silently loses the other, so the message is not what its sender encoded.
    msg_kind = protocol.NEIGHBOUR if kind == "vec_map" else protocol.REPORT
    with pytest.raises(ProtocolError):
        decode(header(msg_kind) + body)


def test_stop_with_an_ok_byte_other_than_0_or_1_is_rejected():
    with pytest.raises(ProtocolError):
        decode(header(protocol.STOP, WORLD) + struct.pack("<BH", 2, 0))


@pytest.mark.parametrize("kind", ["Observation", "Stop"])
def test_world_message_claiming_another_sender_is_rejected(kind):
    # Only the world sends these; a header naming agent 7 is not understood, yet the
    # decoder drops the field and returns a message whose sender reads WORLD.
    encoded = bytearray(EXAMPLES[kind].encode())
    struct.pack_into("<i", encoded, 4, 7)
    with pytest.raises(ProtocolError):
        decode(bytes(encoded))


# --- 4. keys ---------------------------------------------------------------------------

run_ids = st.text(
    alphabet=st.characters(blacklist_characters="/*$#?", blacklist_categories=["Cs"]),
    min_size=1, max_size=12,
).filter(lambda s: s == s.strip() and s != "agent")  # "agent": see the test below


def all_keys(keys: Keys, agents) -> list[str]:
    out = [keys.all_controls, keys.world_control, keys.world_alive, keys.all_agents_alive]
    for i in agents:
        out += [keys.observation(i), keys.neighbour(i), keys.control(i), keys.agent_alive(i)]
    return out


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh matching for the single-chunk wildcard ``*``, the only one these keys use."""
    p, k = pattern.split("/"), key.split("/")
    return len(p) == len(k) and all(a == "*" or a == b for a, b in zip(p, k))


@given(run=run_ids, agents=st.lists(ids, min_size=1, max_size=5))
def test_every_key_of_a_run_is_under_its_prefix(run, agents):
    keys = Keys(run)
    assert keys.prefix == f"swarm/{run}"
    for key in all_keys(keys, agents):
        assert key.startswith(f"swarm/{run}/"), key
        assert "" not in key.split("/"), key


@given(a=run_ids, b=run_ids, agents=st.lists(ids, min_size=1, max_size=5))
def test_two_runs_share_no_key(a, b, agents):
    if a == b:
        return
    ka, kb = all_keys(Keys(a), agents), all_keys(Keys(b), agents)
    assert not set(ka) & set(kb)
    for pattern in ka:
        assert not any(key_matches(pattern, key) for key in kb), pattern


@given(run=run_ids, i=st.integers(1, 2**31 - 1))  # agent ids are positive (scenario.py)
def test_agent_of_key_inverts_the_agent_keys(run, i):
    keys = Keys(run)
    for key in (keys.neighbour(i), keys.control(i), keys.agent_alive(i)):
        assert keys.agent_of_key(key) == i, key
    # world/obs/<i> is the world's key, spoken by the world (WORLD), not by agent i:
    # agent_of_key documents ".../agent/<i>/..." and ".../alive/agent/<i>" only.
    for key in (keys.observation(i), keys.world_control, keys.world_alive,
                keys.all_controls, keys.all_agents_alive):
        assert keys.agent_of_key(key) is None, key


def test_wildcards_match_the_keys_they_name():
    keys = Keys("r1")
    assert key_matches(keys.all_controls, keys.control(5))
    assert not key_matches(keys.all_controls, keys.neighbour(5))
    assert key_matches(keys.all_agents_alive, keys.agent_alive(-3))
    assert not key_matches(keys.all_agents_alive, keys.world_alive)


@pytest.mark.parametrize("run", ["agent"])
def test_agent_of_key_works_for_a_run_named_like_a_key_chunk(run):
    # Keys accepts this run id, but agent_of_key finds the first "agent" chunk (the run
    # id) and returns None for every agent key: the world would ignore every input and
    # liveliness token, and an agent would drop every message of its neighbours.
    keys = Keys(run)
    for key in (keys.neighbour(4), keys.control(4), keys.agent_alive(4)):
        assert keys.agent_of_key(key) == 4, key


@pytest.mark.parametrize("run", ["", "a/b", "a*", " x", "x ", "a$b", "a#", "a?", "/"])
def test_invalid_run_id_raises_naming_it(run):
    with pytest.raises(ValueError) as info:
        Keys(run)
    assert repr(run) in str(info.value)


@pytest.mark.parametrize("run", ["r1", "run-2024-01-01_12.00", "ünïcode", "a b"])
def test_valid_run_ids_are_accepted(run):
    assert Keys(run).prefix == f"swarm/{run}"


# --- 5. encoders refuse what the decoder would reject --------------------------------

TOO_LONG = np.zeros(MAX_DIM + 1)
TWO_D = np.zeros((2, 2))


def _with_vector(v):
    ex = EXAMPLES
    h = ex["ControlMessage"].hold
    return {
        "Observation.own": dataclasses.replace(ex["Observation"], own=v),
        "Observation.sensed": dataclasses.replace(ex["Observation"], sensed={1: v}),
        "NeighbourMessage.estimates": dataclasses.replace(ex["NeighbourMessage"],
                                                          estimates={1: v}),
        "NeighbourMessage.terms": dataclasses.replace(ex["NeighbourMessage"], terms={1: v}),
        "ControlMessage.u": dataclasses.replace(ex["ControlMessage"], u=v),
        "ControlMessage.hold.mate_estimates": dataclasses.replace(
            ex["ControlMessage"], hold=dataclasses.replace(h, mate_estimates={(1, 2): v})),
        "ControlMessage.diagnostics.xi": dataclasses.replace(
            ex["ControlMessage"], diagnostics=Diagnostics({}, {1: v})),
    }


@pytest.mark.parametrize("shape", ["too long", "2-D"])
@pytest.mark.parametrize("where", list(_with_vector(TOO_LONG)))
def test_encoding_refuses_a_vector_the_decoder_would_reject(shape, where):
    m = _with_vector(TOO_LONG if shape == "too long" else TWO_D)[where]
    with pytest.raises(ValueError, match="cannot be encoded"):
        m.encode()


def test_encoding_refuses_a_map_longer_than_max_entries():
    # The decoder rejects a map of MAX_ENTRIES + 1 entries, so the encoder must too:
    # otherwise a sender publishes a message every receiver drops.
    m = NeighbourMessage(1, 0, {i: vec() for i in range(MAX_ENTRIES + 1)}, {}, {})
    with pytest.raises(ValueError):
        m.encode()


@pytest.mark.parametrize("reason", ["x" * (MAX_TEXT + 1), "€" * (MAX_TEXT // 3 + 1)])
def test_encoding_refuses_a_text_longer_than_max_text(reason):
    # Today the encoder cuts the UTF-8 bytes at MAX_TEXT: the reason changes silently, and
    # a cut inside a multi-byte character ("€" is 3 bytes) makes the Stop undecodable.
    assert len(reason.encode("utf-8")) > MAX_TEXT
    with pytest.raises(ValueError):
        Stop(1, reason, False).encode()


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_encoding_refuses_an_observation_at_a_non_finite_time(value):
    m = dataclasses.replace(EXAMPLES["Observation"], t=value)
    with pytest.raises(ValueError):
        m.encode()


@pytest.mark.parametrize("message", [
    pytest.param(Stop(2**32, "x", True), id="tick 2**32"),
    pytest.param(Stop(-1, "world silent", False), id="tick -1"),
    pytest.param(NeighbourMessage(2**31, 0, {}, {}, {}), id="sender 2**31"),
    pytest.param(Observation(INT32_MIN - 1, 0, 0.0, vec(), {}), id="agent below int32"),
    pytest.param(NeighbourMessage(1, 0, {2**31: vec()}, {}, {}), id="map key 2**31"),
    pytest.param(AgentReport(1, 0, {}, -1), id="rejected -1"),
])
def test_encoding_refuses_an_integer_out_of_range_with_value_error(message):
    # Today these raise struct.error, which is not a ValueError: callers catching
    # ValueError (the one family of exceptions) would not catch it.
    with pytest.raises(ValueError):
        message.encode()
