"""The encoding of the wire protocol's messages (``protocol.py``): little-endian, a 12-byte
header (magic ``SW``, version, type, sender, tick) then the body; vectors are float64 so
that a run over the wire equals the in-process reference bit for bit. Every length read
from the wire is capped (a ``ProtocolError``), and the writer refuses what the reader
would reject (a ``ValueError``)."""

from __future__ import annotations

import functools
import math
import struct

import numpy as np

from ..errors import ProtocolError

VERSION = 4  # 3: AgentReport carries cpu_laws; 4: Waiting, StayingOut
MAGIC = b"SW"
HEADER = struct.Struct("<2sBBiI")
MAX_ENTRIES = 4096
MAX_DIM = 64
MAX_TEXT = 4096

# A map of key -> vector is, per entry: the key (int32, or two), the vector's length
# (uint8) and its float64 values. Both sides run on every message of every tick, so each
# map is written in one loop without helper calls, and read, when its vectors share one
# length (what the writer sends), as one packed record array: 3-4 times faster than
# entry by entry for the case study's maps of 2 to 6 vectors. A map with fewer than
# BATCH entries, or ragged or cut short, is read entry by entry, which names the fault.
BATCH = 2
_KEY_HEADS = {1: struct.Struct("<iB"), 2: struct.Struct("<iiB")}


class Writer:
    """Encodes; refuses (ValueError) anything the decoder would reject."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def pack(self, fmt: str, *values):
        try:
            self.parts.append(_struct(fmt).pack(*values))
        except struct.error as exc:
            raise ValueError(f"cannot encode {values} as {fmt!r}: {exc}") from None

    def header(self, kind: int, sender: int, tick: int):
        self.pack(HEADER.format, MAGIC, VERSION, kind, sender, tick)

    def vec(self, v):
        a = _vector(v)
        self.pack("<B", a.size)
        self.parts.append(a.tobytes())

    def count(self, m: dict):
        if len(m) > MAX_ENTRIES:
            raise ValueError(f"map of {len(m)} entries exceeds {MAX_ENTRIES}")
        self.pack("<H", len(m))

    def vec_map(self, m: dict, key_size: int = 1):
        self.count(m)
        head, parts = _KEY_HEADS[key_size], self.parts
        for key in sorted(m):
            a = _vector(m[key])
            try:
                parts.append(head.pack(key, a.size) if key_size == 1
                             else head.pack(*key, a.size))
            except (struct.error, TypeError) as exc:
                raise ValueError(f"cannot encode map key {key!r}: {exc}") from None
            parts.append(a.tobytes())

    def pair_map(self, m: dict):
        self.vec_map(m, 2)

    def count_map(self, m: dict):
        self.count(m)
        for key in sorted(m):
            self.pack("<iQ", key, m[key])

    def text(self, s: str):
        b = s.encode("utf-8")
        if len(b) > MAX_TEXT:
            raise ValueError(f"text of {len(b)} bytes exceeds {MAX_TEXT}")
        self.pack("<H", len(b))
        self.parts.append(b)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def _vector(v) -> np.ndarray:
    a = np.ascontiguousarray(v, dtype="<f8")
    if a.ndim != 1 or a.size > MAX_DIM:
        raise ValueError(f"vector of shape {a.shape} cannot be encoded (1-D, <= {MAX_DIM})")
    return a


@functools.cache
def _entry_dtype(key_size: int, n: int) -> np.dtype:
    """One map entry as the wire has it: key (int32, or two), length (uint8), n float64."""
    key = ("k", "<i4") if key_size == 1 else ("k", "<i4", (key_size,))
    return np.dtype([key, ("n", "u1"), ("v", "<f8", (n,))])


# The compiled struct of a format, compiled once: decoding is on every message's path.
_struct = functools.cache(struct.Struct)


class Reader:
    def __init__(self, data: bytes):
        self.data = data
        self.pos = 0

    def unpack(self, fmt: str):
        s = _struct(fmt)
        end = self.pos + s.size
        if end > len(self.data):
            raise ProtocolError(f"truncated message: needs {end} bytes, has {len(self.data)}")
        values = s.unpack_from(self.data, self.pos)
        self.pos = end
        return values

    def vec(self) -> np.ndarray:
        (n,) = self.unpack("<B")
        if n > MAX_DIM:
            raise ProtocolError(f"vector length {n} exceeds {MAX_DIM}")
        end = self.pos + 8 * n
        if end > len(self.data):
            raise ProtocolError(f"truncated message: needs {end} bytes, has {len(self.data)}")
        out = np.frombuffer(self.data, dtype="<f8", count=n, offset=self.pos).astype(float)
        self.pos = end
        return out

    def count(self) -> int:
        data, pos = self.data, self.pos
        if pos + 2 > len(data):
            raise ProtocolError(f"truncated message: needs {pos + 2} bytes, has {len(data)}")
        n = data[pos] | data[pos + 1] << 8  # "<H"
        self.pos = pos + 2
        if n > MAX_ENTRIES:
            raise ProtocolError(f"map of {n} entries exceeds {MAX_ENTRIES}")
        return n

    @staticmethod
    def _put(out: dict, key, value) -> None:
        if key in out:
            raise ProtocolError(f"map repeats key {key}")
        out[key] = value

    def vec_map(self, key_size: int = 1) -> dict:
        """A map of key -> vector (the hot path of every agent's tick and of the world's)."""
        entries = self.count()
        if entries >= BATCH:
            out = self._entries_at_once(key_size, entries)
            if out is not None:
                return out
        return self._entries_one_by_one(_KEY_HEADS[key_size], key_size, entries)

    def pair_map(self) -> dict:
        return self.vec_map(2)

    def _entries_at_once(self, key_size: int, entries: int) -> dict | None:
        """The map as one packed record array when every vector has the first one's
        length; None to leave a map that is not so, or is cut short, to the loop."""
        data, pos = self.data, self.pos
        at = pos + 4 * key_size  # the first entry's length
        if at >= len(data) or not 0 < data[at] <= MAX_DIM:
            return None
        dtype = _entry_dtype(key_size, data[at])
        size = dtype.itemsize
        end = pos + entries * size
        if end > len(data) or data[at:end:size] != data[at:at + 1] * entries:
            return None
        rec = np.frombuffer(data, dtype=dtype, count=entries, offset=pos)
        keys = rec["k"].tolist()
        if key_size != 1:
            keys = [tuple(k) for k in keys]
        out = dict(zip(keys, rec["v"].astype(float)))  # rows of one fresh array
        if len(out) != entries:
            seen: set = set()
            for key in keys:
                if key in seen:
                    raise ProtocolError(f"map repeats key {key}")
                seen.add(key)
        self.pos = end
        return out

    def _entries_one_by_one(self, head: struct.Struct, key_size: int, entries: int) -> dict:
        out: dict = {}
        data, pos, size = self.data, self.pos, len(self.data)
        for _ in range(entries):
            if pos + head.size > size:
                raise ProtocolError(f"truncated message: needs {pos + head.size} bytes, "
                                    f"has {size}")
            *parts, n = head.unpack_from(data, pos)
            pos += head.size
            if n > MAX_DIM:
                raise ProtocolError(f"vector length {n} exceeds {MAX_DIM}")
            end = pos + 8 * n
            if end > size:
                raise ProtocolError(f"truncated message: needs {end} bytes, has {size}")
            key = parts[0] if key_size == 1 else tuple(parts)
            if key in out:
                raise ProtocolError(f"map repeats key {key}")
            out[key] = np.frombuffer(data, dtype="<f8", count=n, offset=pos).astype(float)
            pos = end
        self.pos = pos
        return out

    def count_map(self) -> dict:
        out: dict = {}
        for _ in range(self.count()):
            key, value = self.unpack("<iQ")
            self._put(out, key, value)
        return out

    def text(self) -> str:
        (n,) = self.unpack("<H")
        if n > MAX_TEXT:
            raise ProtocolError(f"text of {n} bytes exceeds {MAX_TEXT}")
        (raw,) = self.unpack(f"<{n}s")
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ProtocolError(f"text is not UTF-8: {exc}") from None

    def end(self):
        if self.pos != len(self.data):
            raise ProtocolError(f"{len(self.data) - self.pos} trailing bytes after the message")


def finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise ProtocolError(f"{name} is not finite: {value}")
    return value
