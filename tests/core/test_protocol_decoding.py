"""Tests of core.wire.protocol's decoder on garbage, truncations, bit flips, foreign headers."""

from __future__ import annotations

import math
import struct
import tracemalloc

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import EXAMPLE_IDS, EXAMPLES, KNOWN_TYPES, any_message, ids, ticks
from swarm_runtime.core.wire import protocol
from swarm_runtime.core.errors import ProtocolError
from swarm_runtime.core.wire.codec import HEADER, MAGIC, MAX_DIM, MAX_ENTRIES, MAX_TEXT, VERSION
from swarm_runtime.core.wire.protocol import WORLD, Recorded, decode

# decode must raise ProtocolError, and nothing else, on anything that is not a message
# of the protocol: arbitrary bytes, truncations, bit flips, foreign headers, trailing
# bytes and lengths declared far beyond what the bytes hold (the caps must fire before
# any allocation).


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


@pytest.mark.parametrize("kind", [0, len(protocol.MESSAGE_TYPES) + 1, 128, 255])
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
        lines = lines_run(lambda: decode(data))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # A decoder that trusted the length would loop 65535 times or allocate megabytes.
    assert lines < LINES_OF_ONE_DECODE, lines
    assert peak < 64 * 1024, f"peak allocation {peak} bytes for a {len(data)}-byte message"


def test_twenty_byte_message_declaring_65535_entries_returns_promptly():
    data = (header(protocol.NEIGHBOUR) + struct.pack("<H", 0xFFFF)).ljust(20, b"\x00")
    assert len(data) == 20
    assert lines_run(lambda: decode(data)) < LINES_OF_ONE_DECODE


LINES_OF_ONE_DECODE = 2000  # Python lines a rejection takes, far below one per entry


def lines_run(call) -> int:
    """The Python lines that ``call()`` runs before it raises a ProtocolError (counted with
    sys.settrace: the work done, where a clock would measure the machine's load)."""
    import sys
    count = 0

    def trace(frame, event, arg):
        nonlocal count
        if event == "line":
            count += 1
        return trace

    sys.settrace(trace)
    try:
        with pytest.raises(ProtocolError):
            call()
    finally:
        sys.settrace(None)
    return count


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
