"""A live Foxglove view of a run: the recorder serves what it records over the Foxglove
WebSocket protocol (foxglove-sdk), while it records.

``swarm up FILE --foxglove [PORT]`` (default 8765), then in Foxglove: Open connection,
Foxglove WebSocket, ``ws://localhost:PORT``. The channels are the recording's own, with the
same topics, schemas, encodings (Foxglove's protobuf messages, the swarm's JSON) and log
times (``recording.py``): ``/world/poses`` (``foxglove.PosesInFrame``) and ``/world/scene``
(``foxglove.SceneUpdate``) for the 3D panel, ``/derived/task/<i>`` and
``/derived/estimate/<i>/<j>`` (the funnels and the observer bounds, for the Plot panel), and
every protocol message on its key. So a layout made on a recording works live, and back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..core.errors import require
from .recording import MESSAGE_ENCODING, SCHEMAS

if TYPE_CHECKING:
    import foxglove

DEFAULT_PORT = 8765


class FoxgloveSink:
    """A Foxglove WebSocket server on ``host:port`` and a channel per (topic, schema)."""

    def __init__(self, port: int, run: str, host: str = "127.0.0.1"):
        self.fox = require("foxglove", "viz", "--foxglove")
        self.context = self.fox.Context()
        self.server = self.fox.start_server(name=f"swarm-runtime {run}", host=host, port=port,
                                            context=self.context)
        self.port = self.server.port
        self.channels: dict[tuple[str, str], foxglove.Channel] = {}

    def log(self, topic: str, schema: str, data: bytes, log_time_ns: int) -> None:
        """Send one message, already encoded as the recording encodes it (``data``)."""
        channel = self.channels.get((topic, schema))
        if channel is None:
            encoding, schema_data = SCHEMAS[schema]
            channel = self.fox.Channel(
                topic, schema=self.fox.Schema(name=schema, encoding=encoding, data=schema_data),
                message_encoding=MESSAGE_ENCODING[encoding], context=self.context)
            self.channels[(topic, schema)] = channel
        channel.log(data, log_time=log_time_ns)

    def close(self) -> None:
        self.server.stop()


class Tee:
    """A recording writer that also serves every message it writes to a FoxgloveSink."""

    def __init__(self, writer, sink: FoxgloveSink):
        self.writer, self.sink = writer, sink

    def write(self, topic: str, schema: str, message, t_ns: int) -> bytes:
        data = self.writer.write(topic, schema, message, t_ns)
        self.sink.log(topic, schema, data, self.writer.log_time(t_ns))
        return data

    def log_time(self, t_ns: int) -> int:
        return self.writer.log_time(t_ns)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.writer.metadata(name, data)

    def flush(self) -> None:
        self.writer.flush()

    def flushed_whole(self) -> bool:
        return self.writer.flushed_whole()

    def close(self) -> None:
        try:
            self.writer.close()
        finally:
            self.sink.close()

    def abandon(self) -> None:
        try:
            self.writer.abandon()
        finally:
            self.sink.close()
