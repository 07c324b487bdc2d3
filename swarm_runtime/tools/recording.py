"""MCAP recordings of a run: channels, schemas, a crash-safe writer and a tolerant reader.

Layout of a recording. The swarm's own channels are JSON with a JSON schema (Foxglove's
Plot and Raw Messages panels open them); the views' channels are Foxglove's own messages in
protobuf, with Foxglove's schemas (its 3D panel shows them, and Rerun's MCAP importer turns
them into entities):

- ``<key>`` for every protocol key, without ``swarm/<run>`` (``/world/obs/3`` ...): the
  decoded message, with the schema of its type (``swarm.Observation`` ...);
- ``/world/poses`` (``foxglove.PosesInFrame``): every agent's pose at each tick;
- ``/tf`` (``foxglove.FrameTransforms``): per tick, the frame ``robot_<i>`` of each robot
  in the frame ``world``;
- ``/robots/<i>`` (``foxglove.PointCloud``, one point): robot i's position, an entity of
  its own in Rerun;
- ``/world/scene`` (``foxglove.SceneUpdate``): per tick, the robots, the communication and
  task links, the target regions and the observers' uncertainty regions (``scene.py``);
- ``/derived/task/<i>``: per tick, agent i's estimated robustness rho_hat, its funnel
  (rho_max, rho_max - Gamma_bar), e, and the true robustness;
- ``/derived/estimate/<i>/<j>``: per tick, agent i's disagreement on agent j against
  rho, and its true error x_hat - x against delta;
- ``/recorder/status``: what the recorder counted, at the end, and what ended it (``ended``).

Metadata ``scenario`` (the TOML text, run id) and ``design`` (the full design as JSON)
make a recording describe itself. Metadata ``start`` holds the wall-clock start of the
recording (``unix_ns``, and ``utc`` in ISO 8601), the recorder's command line and the host.
Log and publish times, and the Foxglove messages' timestamps, are that start plus the
simulation time, so that viewers show the run's date; ``read_recording`` and
``recorded_until`` subtract it, and give simulation time. (Recordings without ``start``
metadata, from before, have simulation time as log time.)

The file is chunked and zstd-compressed, with message indexes and a summary, so that
Foxglove seeks in it and indexed readers (``mcap.reader.make_reader``) read it.

Crash safety: the recorder ends a chunk (``RecordingWriter.flush``) every few ticks,
before it tells the world what is on disk (``recorder.ACK_EVERY``), so a recorder
killed with SIGKILL loses at most the chunk in progress; ``read_recording`` reads up to
the break and says where it ended.
"""

from __future__ import annotations

import datetime
import json
import math
import shlex
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import orjson
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from .. import __version__
from ..core.wire import protocol
from ..core.errors import SwarmError
from ..core.verdict import Verdict

# The recorder writes every message of the run, so its JSON encoder sets how fast a run
# can go with a recording: orjson writes arrays directly and, as ``plain`` does, writes
# non-finite floats as null (JSON has no NaN), about 10 times faster than json + plain.
ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS
RECORD_SIZE_LIMIT = 64 * 1024 * 1024  # no message of ours comes near; a corrupt length would


class RecordingError(SwarmError, ValueError):
    """A file that is not a readable swarm recording."""


def _object_schema(title: str, properties: dict) -> bytes:
    return json.dumps({"title": title, "type": "object", "properties": properties}).encode()


NUMBER = {"type": "number"}
VECTOR = {"type": "array", "items": {"type": ["number", "null"]}}
# A field's annotation in core.wire.protocol -> its JSON schema (as message_json writes it).
_FIELD_TYPES: dict[str, dict] = {"int": {"type": "integer"},
                                 "float": {"type": ["number", "null"]},
                                 "str": {"type": "string"}, "bool": {"type": "boolean"},
                                 "np.ndarray": VECTOR, "dict": {"type": "object"}}


def _message_properties(cls) -> dict:
    """The JSON schema properties of a protocol message class, from its fields."""
    properties = {"type": {"type": "string", "const": cls.__name__},
                  "sender": {"type": "integer"}}
    for name, f in cls.__dataclass_fields__.items():
        annotation = str(f.type).replace(" | None", "")
        nested = getattr(protocol, annotation, None)
        if hasattr(nested, "__dataclass_fields__"):
            properties[name] = {"type": ["object", "null"],
                                "properties": _message_properties(nested)}
            del properties[name]["properties"]["type"], properties[name]["properties"]["sender"]
        else:
            properties[name] = _FIELD_TYPES[annotation]
    return properties


def message_schema_name(message) -> str:
    """The schema of a protocol message's channel: one per message type."""
    return f"swarm.{type(message).__name__}"


# The views' messages, in Foxglove's protobuf schemas (foxglove-schemas-protobuf): Foxglove
# shows them natively, and Rerun's MCAP importer decodes these types into entities
# (Transform3D, InstancePoses3D, Points3D); a SceneUpdate it keeps as a decoded message.
FOXGLOVE_TYPES = (PosesInFrame, FrameTransforms, PointCloud, SceneUpdate)
MESSAGE_ENCODING = {"jsonschema": "json", "protobuf": "protobuf"}  # schema's -> messages'

JSON_SCHEMAS = {
    **{f"swarm.{cls.__name__}": _object_schema(f"swarm.{cls.__name__}", _message_properties(cls))
       for cls in protocol.MESSAGE_TYPES},
    "swarm.TaskFunnel": _object_schema("swarm.TaskFunnel", {
        "t": NUMBER, "tick": {"type": "integer"}, "rho_hat": NUMBER, "rho_true": NUMBER,
        "rho_max": NUMBER, "funnel_lower": NUMBER, "Gamma_bar": NUMBER, "e": NUMBER}),
    "swarm.EstimateBound": _object_schema("swarm.EstimateBound", {
        "t": NUMBER, "tick": {"type": "integer"}, "xi": VECTOR, "rho": NUMBER,
        "error": VECTOR, "delta": NUMBER, "max_xi_over_rho": NUMBER,
        "max_error_over_delta": NUMBER}),
    "swarm.RecorderStatus": _object_schema("swarm.RecorderStatus", {
        "received": {"type": "object"}, "rejected": {"type": "integer"},
        "last_tick": {"type": "integer"}, "ended": {"type": "string"}}),
}
# Every channel's schema: name -> (schema encoding, schema data).
SCHEMAS: dict[str, tuple[str, bytes]] = {
    **{name: ("jsonschema", data) for name, data in JSON_SCHEMAS.items()},
    **{cls.DESCRIPTOR.full_name: ("protobuf", build_file_descriptor_set(cls).SerializeToString())
       for cls in FOXGLOVE_TYPES},
}


def plain(value):
    """JSON-ready: arrays to lists, non-finite floats to null (JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if hasattr(value, "tolist"):
        return plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


CHUNK_LIMIT = 8 * 1024 * 1024  # [bytes] a chunk ends here at the latest (flush ends it sooner)


LIBRARY = f"swarm-runtime {__version__}"  # the MCAP header's library field


def start_metadata(start_ns: int, command: list[str] | None = None) -> dict[str, str]:
    """The ``start`` metadata: the wall-clock start (ns since the epoch, and ISO 8601 UTC),
    the command line (the process's arguments by default) and the host."""
    utc = datetime.datetime.fromtimestamp(start_ns // 10**9, datetime.UTC)
    return {"unix_ns": str(start_ns),
            "utc": f"{utc:%Y-%m-%dT%H:%M:%S}.{start_ns % 10**9:09d}Z",
            "command": shlex.join(sys.argv if command is None else command),
            "host": socket.gethostname()}


def recording_size(d) -> int:
    """About the bytes of a recording of a run of design ``d`` to its horizon: a fixed part
    (metadata, schemas, summary), and per tick a part per agent (its observation, input,
    scene and funnel channels) and one per estimate (its bound channel). The rates are
    fitted to the case study's and a 4-robot ring's recordings (12.45 MB, 0.53 MB), which
    overestimate by 5% and 10%; a swarm up that has less free space warns before tick 0."""
    return 32 * 1024 + (int(round(d.scenario.horizon / d.scenario.tick)) + 1) * \
        recording_tick_size(d)


def recording_tick_size(d) -> int:
    """About the bytes a tick adds to a recording (see ``recording_size``)."""
    return 550 * len(d.scenario.agents) + 130 * len(d.bounds)


class RecordingWriter:
    """A chunked, zstd-compressed MCAP writer; ``flush()`` ends the chunk in progress and
    puts it on disk. Channels are registered on first use.

    Times given to ``write`` are simulation times; the file holds them plus ``start_ns``,
    the wall-clock start (now, by default), which the ``start`` metadata records."""

    def __init__(self, path: str | Path, start_ns: int | None = None,
                 command: list[str] | None = None):
        Path(path).parent.mkdir(parents=True, exist_ok=True)  # e.g. a fresh compose mount
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.file = open(path, "wb")
        # The data section's CRC goes in the file's end: a reader then knows whether any
        # byte changed after it was written (a killed writer leaves none to check).
        self.writer = Writer(self.file, use_chunking=True, chunk_size=CHUNK_LIMIT,
                             compression=CompressionType.ZSTD, enable_data_crcs=True)
        self.writer.start(profile="", library=LIBRARY)
        # Before any message: a reader reading a stream knows the start when it needs it.
        self.writer.add_metadata("start", start_metadata(self.start_ns, command))
        self.schemas = {name: self.writer.register_schema(name, encoding, data)
                        for name, (encoding, data) in SCHEMAS.items()}
        self.channels: dict[tuple[str, str], int] = {}
        self.count = 0
        self.path = Path(path)
        self.synced = 0  # [bytes] the file's length the system had at the last flush

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.writer.add_metadata(name, data)

    def log_time(self, t_ns: int) -> int:
        """The log time in the file [ns since the epoch] of simulation time ``t_ns``."""
        return self.start_ns + max(int(t_ns), 0)

    def write(self, topic: str, schema: str, message, t_ns: int) -> bytes:
        """Write one message at simulation time ``t_ns``; return its bytes (a live view
        sends the same bytes). ``message`` is a dict for a JSON schema, a protobuf message
        for a protobuf one (``SCHEMAS``).

        A channel per topic and schema: a key that carries two message types (the world's
        control key: Stop and Membership; an agent's: its inputs and its final report)
        has a channel for each, under the key's one topic.
        """
        channel = self.channels.get((topic, schema))
        if channel is None:
            channel = self.writer.register_channel(topic, MESSAGE_ENCODING[SCHEMAS[schema][0]],
                                                   self.schemas[schema])
            self.channels[(topic, schema)] = channel
        data = (orjson.dumps(message, option=ORJSON_OPTIONS) if isinstance(message, dict)
                else message.SerializeToString())
        log_time = self.log_time(t_ns)
        self.writer.add_message(channel, log_time=log_time, data=data, publish_time=log_time,
                                sequence=self.count)
        self.count += 1
        return data

    def flush(self) -> None:
        """End the chunk in progress (compressed, with its message indexes) and hand it to
        the system (the file's buffer too), so that a reader finds it."""
        self.writer.flush()
        self.file.flush()
        self.synced = self.file.tell()

    def flushed_whole(self) -> bool:
        """After a ``flush`` the disk refused: whether its chunk is whole in the file all
        the same (the disk filled in the message indexes that follow it), so that a reader
        has every message written before that flush. The records after the last good
        flush are walked by their headers (opcode, length), up to the first chunk."""
        try:
            size = self.path.stat().st_size
            with open(self.path, "rb") as f:
                at = self.synced
                while at + 9 <= size:
                    f.seek(at)
                    head = f.read(9)
                    end = at + 9 + int.from_bytes(head[1:], "little")
                    if head[0] == Opcode.CHUNK:
                        return end <= size
                    at = end
        except OSError:
            pass
        return False

    def close(self) -> None:
        self.writer.finish()
        self.file.close()

    def abandon(self) -> None:
        """Close the file as it is, after a write the disk refused: no summary (the reader
        takes the file up to its last whole chunk), and no error if the last bytes in the
        buffer cannot be written either."""
        try:
            self.file.close()
        except OSError:
            pass


@dataclass
class Recording:
    """What a recording holds, read tolerantly."""

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    topics: dict[int, str] = field(default_factory=dict)
    # (topic, simulation time [ns], message): a dict from a JSON channel, a protobuf
    # message (foxglove.PosesInFrame ...) from a protobuf one.
    messages: list[tuple[str, int, Any]] = field(default_factory=list)
    complete: bool = True
    end_note: str = ""


# Errors that only a byte changed inside a record whole on disk raises (a file cut short
# ends in an incomplete record instead): the recording is then damaged, not broken off.
DAMAGE = {"CRCValidationError": "a CRC (of a chunk or of the data section) does not match",
          "ZstdError": "a compressed chunk does not decompress"}


def start_ns(metadata: dict[str, str] | None) -> int:
    """The wall-clock start [ns] that a recording's ``start`` metadata gives (0 without
    one: the log times of older recordings are simulation time)."""
    if metadata is None:
        return 0
    try:
        return int(metadata["unix_ns"])
    except (KeyError, ValueError):
        raise RecordingError(f"its 'start' metadata has no time in ns: {metadata!r:.80}") \
            from None


class _Decoders:
    """A message's bytes to what ``Recording.messages`` holds, by its channel's encoding:
    JSON to a dict; protobuf to Foxglove's message class (foxglove-schemas-protobuf), so
    that two reads give equal messages, or, for another schema, to the class that
    mcap-protobuf-support builds from the file's. Other encodings: the bytes as they are."""

    FOXGLOVE = {cls.DESCRIPTOR.full_name: cls for cls in FOXGLOVE_TYPES}

    def __init__(self) -> None:
        self.schemas: dict[int, Schema] = {}
        self.protobuf = DecoderFactory()
        self.by_channel: dict[int, object] = {}

    def add(self, channel: Channel) -> None:
        schema = self.schemas.get(channel.schema_id)
        if channel.message_encoding == "json":
            self.by_channel[channel.id] = json.loads
        elif (channel.message_encoding == "protobuf" and schema is not None
              and schema.name in self.FOXGLOVE):
            self.by_channel[channel.id] = self.FOXGLOVE[schema.name].FromString
        else:
            self.by_channel[channel.id] = self.protobuf.decoder_for(
                channel.message_encoding, schema) or bytes

    def decode(self, channel_id: int, data: bytes):
        return self.by_channel[channel_id](data)  # type: ignore[operator]


def read_recording(path: str | Path, progress=None) -> Recording:
    """Read every record up to the end or the first break; never raise past a break.

    Log times come back as simulation time: the file's, less the ``start`` metadata's.
    Raises RecordingError only if the file is not an MCAP file at all or holds no run.
    """
    path = Path(path)
    try:
        stream = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    rec = Recording(path)
    size = path.stat().st_size
    with stream:
        try:
            reader = StreamReader(stream, record_size_limit=RECORD_SIZE_LIMIT,
                                  validate_crcs=True)
            records = reader.records
            decoders, start = _Decoders(), 0
            for n, record in enumerate(records):
                if isinstance(record, Message):
                    topic = rec.topics.get(record.channel_id)
                    if topic is None:
                        raise RecordingError(f"message on unknown channel {record.channel_id}")
                    rec.messages.append((topic, record.log_time - start,
                                         decoders.decode(record.channel_id, record.data)))
                elif isinstance(record, Channel):
                    rec.topics[record.id] = record.topic
                    decoders.add(record)
                elif isinstance(record, Schema):
                    decoders.schemas[record.id] = record
                elif isinstance(record, Metadata):
                    rec.metadata[record.name] = dict(record.metadata)
                    if record.name == "start":  # the writer puts it before any message
                        start = start_ns(rec.metadata["start"])
                if progress is not None and n % 20000 == 0:
                    progress(stream.tell() / max(size, 1))
        except Exception as exc:  # noqa: BLE001 - a broken file raises many kinds; see below
            # mcap raises McapError, EndOfFile, struct.error, UnicodeDecodeError, ValueError,
            # OverflowError or MemoryError on truncated or corrupted input (measured).
            if isinstance(exc, RecordingError):
                raise RecordingError(f"{path}: {exc}") from None
            if not rec.messages and not rec.metadata:
                raise RecordingError(f"{path}: not a readable MCAP recording "
                                     f"({type(exc).__name__}: {exc})") from None
            rec.complete = False
            last = rec.messages[-1][1] / 1e9 if rec.messages else 0.0
            if type(exc).__name__ in DAMAGE:
                rec.end_note = (f"the recording is damaged: {DAMAGE[type(exc).__name__]} "
                                f"({exc}): bytes changed after they were written, so none "
                                f"of its {len(rec.messages)} messages can be trusted")
                return _checked(rec, path)
            rec.end_note = (f"the recording breaks after {len(rec.messages)} messages "
                            f"(at t = {last:.3f} s): {type(exc).__name__}"
                            + (f": {exc}" if str(exc) else ""))
    return _checked(rec, path)


def _checked(rec: Recording, path: Path) -> Recording:
    if "scenario" not in rec.metadata:
        raise RecordingError(f"{path}: no 'scenario' metadata: not a swarm recording")
    return rec


def recorded_until(path: str | Path) -> tuple[float | None, str]:
    """(the log time of the last message [s], why the file is unfinished, or "").

    Fast for a finished file: the summary's statistics, read from the footer. A file
    whose writer died has none; it is then scanned to its break (without decoding any
    message). Raises RecordingError if it is not an MCAP file at all.
    """
    from mcap.reader import make_reader
    path = Path(path)
    try:
        with open(path, "rb") as stream:
            try:
                reader = make_reader(stream)
                summary = reader.get_summary()
            except Exception:  # noqa: BLE001 - no footer: the writer did not finish
                summary = None
            if summary is not None and summary.statistics is not None:
                start = 0
                if any(m.name == "start" for m in summary.metadata_indexes):
                    start = start_ns(next(dict(m.metadata) for m in reader.iter_metadata()
                                          if m.name == "start"))
                return (summary.statistics.message_end_time - start) / 1e9, ""
            stream.seek(0)
            last, note, start = None, "", 0
            try:  # chunks as they are (their end times), not decompressed
                for record in StreamReader(stream, record_size_limit=RECORD_SIZE_LIMIT,
                                           emit_chunks=True, validate_crcs=True).records:
                    if isinstance(record, Chunk):
                        last = max(last or 0, record.message_end_time - start)
                    elif isinstance(record, Message):  # an unchunked file
                        last = max(last or 0, record.log_time - start)
                    elif isinstance(record, Metadata) and record.name == "start":
                        start = start_ns(dict(record.metadata))
            except Exception as exc:  # noqa: BLE001 - as in read_recording
                if last is None:
                    raise RecordingError(f"{path}: not a readable MCAP recording "
                                         f"({type(exc).__name__}: {exc})") from None
                note = f"the file breaks at byte {stream.tell()}: {type(exc).__name__}"
            return (last / 1e9 if last is not None else None), note or "no summary"
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None


def fault_events(path: str | Path) -> list[dict]:
    """The world's fault events (``FaultEvent`` on ``/world/faults``) in a recording, in
    the order written, up to its end or first break: a file the recorder is still writing
    is read as far as it is on disk. No file, or not an MCAP file: none.

    Only the messages of that topic are decoded, so a long recording costs its chunks'
    decompression and little more (``swarm status`` reads it while the run goes on).
    """
    events: list[dict] = []
    try:
        stream = open(path, "rb")
    except OSError:
        return events
    with stream:
        channels: set[int] = set()
        try:
            for record in StreamReader(stream, record_size_limit=RECORD_SIZE_LIMIT).records:
                if isinstance(record, Channel) and record.topic == "/world/faults":
                    channels.add(record.id)
                elif isinstance(record, Message) and record.channel_id in channels:
                    events.append(json.loads(record.data))
        except Exception:  # noqa: BLE001 - the break of a file in progress (see read_recording)
            pass
    return events


__all__ = ["RecordingWriter", "read_recording", "recorded_until", "Recording", "RecordingError",
           "fault_events", "plain", "McapError", "start_ns", "start_metadata", "SCHEMAS",
           "FOXGLOVE_TYPES"]


def coverage_gap(path: Path, verdict: Verdict | None) -> str:
    """Why the recording at ``path`` does not cover the run the verdict describes ("" if
    it does): missing, unreadable, broken off, or ending before the world's last tick."""
    if not path.exists():
        return "recording missing: the recorder wrote no file"
    try:
        last, unfinished = recorded_until(path)
    except RecordingError as exc:
        return f"recording unreadable: {exc}"
    if verdict is None:
        return ""  # nothing to compare with: the world's own failure says it
    tick = verdict.timing.tick
    end = verdict.ticks * tick if tick else None
    ends = f"ends at t = {last:.3f} s" if last is not None else "holds no message"
    of = f" of {end:.3f} s" if end is not None else ""
    if unfinished:
        return f"recording incomplete: {ends}{of} ({unfinished})"
    if end is not None and (last is None or last < end - tick / 2):
        return f"recording incomplete: {ends}{of}"
    return ""
