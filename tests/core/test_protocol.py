"""Tests of core.wire.protocol's messages: round trips, canonical encoding, encoder refusals.

Every message type must survive ``decode(m.encode())`` field by field, with float64
vectors and scalars compared bit for bit (-0.0, inf, NaN payloads, subnormals), and its
encoding must be deterministic and independent of dict insertion order. An encoder must
refuse, with ValueError, what the decoder would reject. What the decoder must reject is
in test_protocol_decoding.py, the key layout of a run in test_protocol_keys.py.
"""

from __future__ import annotations

import dataclasses
import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from helpers import EXAMPLE_IDS, EXAMPLES, INT32_MIN, STRATEGIES, any_message, bits_of, vec
from swarm_runtime.core.errors import ProtocolError
from swarm_runtime.core.wire import codec
from swarm_runtime.core.wire.codec import BATCH, HEADER, MAX_DIM, MAX_ENTRIES, MAX_TEXT
from swarm_runtime.core.wire.protocol import (WORLD, AgentReport, ControlMessage, Diagnostics,
                                              Hold, NeighbourMessage, Observation, Stop, decode)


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
                                         "cpu_main_thread": 0.0, "cpu_laws": 0.0}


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


# --- long maps: one record array, the loop's bytes -------------------------------------

def _long_maps(rng, entries: int, n: int):
    keys = rng.choice(np.arange(-1000, 1000), size=entries, replace=False).tolist()
    vectors = {k: rng.normal(size=n) for k in keys}
    pairs = {(k, k + 1): rng.normal(size=n) for k in keys}
    return vectors, pairs


@pytest.mark.parametrize("entries", [BATCH - 1, BATCH, BATCH + 13])
@pytest.mark.parametrize("n", [1, 3, MAX_DIM])
def test_a_long_map_travels_as_one_record_array_with_the_loops_bytes(monkeypatch, entries, n):
    """Maps of BATCH or more equal-length vectors are written and read at once: the
    bytes are the ones the entry-by-entry loop writes, and they read back bit for bit."""
    rng = np.random.default_rng(entries * 100 + n)
    vectors, pairs = _long_maps(rng, entries, n)
    hold = Hold(vectors, vectors, pairs, {})
    messages = [NeighbourMessage(4, 9, vectors, vectors, vectors),
                ControlMessage(4, 9, vec(1.0, 2.0), hold, Diagnostics(vectors, vectors))]
    fast = [m.encode() for m in messages]
    monkeypatch.setattr(codec, "BATCH", 10**9)
    assert [m.encode() for m in messages] == fast
    slow = [decode(data) for data in fast]
    monkeypatch.undo()
    for m, data, loop in zip(messages, fast, slow):
        assert_same(m, decode(data))
        assert_same(loop, decode(data))


def test_a_long_map_of_mixed_lengths_is_read_entry_by_entry():
    rng = np.random.default_rng(5)
    mixed = {k: rng.normal(size=1 + k % 3) for k in range(BATCH + 4)}
    assert_round_trip(NeighbourMessage(2, 1, mixed, {}, {}))


def test_a_long_map_that_repeats_a_key_or_is_cut_short_is_refused():
    rng = np.random.default_rng(6)
    vectors, _ = _long_maps(rng, BATCH + 2, 3)
    data = NeighbourMessage(2, 1, vectors, {}, {}).encode()
    keys = sorted(vectors)
    first, second = (struct.pack("<i", k) for k in keys[:2])
    repeated = data.replace(second, first, 1)
    with pytest.raises(ProtocolError, match=f"map repeats key {keys[0]}"):
        decode(repeated)
    for cut in (HEADER.size + 40, len(data) // 2, len(data) - 1):
        with pytest.raises(ProtocolError, match="truncated"):
            decode(data[:cut])
