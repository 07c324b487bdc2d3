"""Where a running swarm is, found by its run id, for the commands that join one
(``swarm fault``, ``swarm status``).

``swarm up`` writes ``run.json`` into the run's folder (``runs/<id>/`` unless ``--out``
says otherwise): ``{"run": ID, "endpoint": "tcp/127.0.0.1:PORT", "secure": DIR | null}``.
A command given ``--run ID`` reads it there (or under ``--runs DIR``), so that nobody copies
a port by hand. ``--connect ENDPOINT`` wins over the file's endpoint; with neither, the
embedded default (``tcp/127.0.0.1:7447``, what a compose stack listens on) is tried, and a
run found nowhere is an ``UnknownRun`` that names every place searched.
"""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import SwarmError

RUNS = "runs"  # swarm up's folder of runs: runs/<run id>/run.json, relative to where it ran
RUN_FILE = "run.json"


class UnknownRun(SwarmError):
    """A run id that no run.json names and no world answers for."""


@dataclass(frozen=True)
class RunAddress:
    """How to reach one run: its endpoint, its certificates, and where that was read.

    ``run_file`` is the run.json the endpoint or the certificates came from (None when
    none was found: the endpoint is then ``--connect`` or the embedded default);
    ``searched`` are the files looked for, in order.
    """

    run: str
    endpoint: str
    secure: str | None
    run_file: Path | None
    searched: tuple[Path, ...]
    given: bool  # the endpoint was given (--connect), not read from a file or defaulted

    @property
    def known(self) -> bool:
        """Whether the run is known other than by trying the default endpoint."""
        return self.run_file is not None or self.given

    @property
    def folder(self) -> Path | None:
        return None if self.run_file is None else self.run_file.parent

    def unknown(self) -> UnknownRun:
        """The error for a run found nowhere: the files searched and the endpoint tried."""
        where = " or ".join(str(p) for p in self.searched)
        return UnknownRun(f"unknown run {self.run!r}: no {where} (swarm up writes "
                          f"{RUNS}/<id>/{RUN_FILE}; --runs DIR looks in DIR), and no world of "
                          f"that run answers on {self.endpoint} (--connect ENDPOINT names "
                          f"another)")


def candidates(run: str, runs: str | Path) -> tuple[Path, ...]:
    """The files that may hold run ``run``'s address: ``RUNS/<run>/run.json``, then
    ``RUNS/run.json`` (a folder given to ``swarm up --out``)."""
    base = Path(runs)
    return base / run / RUN_FILE, base / RUN_FILE


def read_run_file(path: Path, run: str) -> dict | None:
    """The run.json at ``path`` if it is run ``run``'s, None if there is none or it names
    another run; a SwarmError naming the file if it is not what ``swarm up`` writes."""
    try:
        text = path.read_text(encoding="utf-8")
    except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
        return None
    except OSError as exc:
        raise SwarmError(f"{path}: cannot read it: {exc.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SwarmError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("run"), str) \
            or not isinstance(data.get("endpoint"), str) \
            or not isinstance(data.get("secure"), (str, type(None))):
        raise SwarmError(f"{path}: expected {{\"run\": ID, \"endpoint\": ENDPOINT, "
                         f"\"secure\": DIR or null}}, as swarm up writes it")
    return data if data["run"] == run else None


def locate(run: str, runs: str | Path | None, connect: str | None, secure: str | None,
           default_endpoint: str) -> RunAddress:
    """Where run ``run`` is: the endpoint ``connect``, else its run.json's, else
    ``default_endpoint``; the certificates ``secure``, else its run.json's.

    Parameters
    ----------
    runs : the folder of runs to search (None: ``RUNS``).
    default_endpoint : the embedded default, for ``secure`` as given or as read (tls/ or tcp/).
    """
    searched = candidates(run, runs if runs is not None else RUNS)
    found = next(((path, data) for path in searched
                  if (data := read_run_file(path, run)) is not None), None)
    if found is None:
        return RunAddress(run, connect or default_endpoint, secure, None, searched,
                          connect is not None)
    path, data = found
    return RunAddress(run, connect or data["endpoint"],
                      secure if secure is not None else data["secure"], path, searched,
                      connect is not None)


def listening(endpoint: str, timeout: float = 1.0) -> bool:
    """Whether something accepts TCP connections at a tcp/ or tls/ ``endpoint`` (True for
    any other kind, which is left to Zenoh to try)."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return True
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError:
        return False
    return True


def locate_run(args) -> RunAddress:
    """``locate`` from the flags of ``swarm fault`` and ``swarm status`` (``--run``,
    ``--runs``, ``--connect``, ``--secure``). A run found nowhere, where nothing listens on
    the default endpoint either, is an ``UnknownRun`` at once: no session waits for a
    world that cannot be there."""
    from ..runtime.transport import default_endpoint
    address = locate(args.run, args.runs, args.connect, args.secure, default_endpoint(args))
    if not address.known and not listening(address.endpoint):
        raise address.unknown()
    return address
