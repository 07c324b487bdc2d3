"""Rerun views of a run, live (from the recorder) or offline (``swarm replay``).

What is streamed, with simulation time as the timeline ``sim_time``:

- ``world/agents``: positions, labelled; ``world/trails/<i>``: each agent's path so far;
- ``world/comm_graph``: the communication links between the current positions (live: red
  while a fault drops their messages, amber while it delays them, as in ``scene.py``);
- ``world/targets``: the target regions of the tasks' point predicates;
- ``world/estimates/<i>_<j>``: each estimate a task reads, at x_hat with its uncertainty
  region of radius sqrt(2) delta(t) (the paper's Fig. 4a);
- ``plots/observer/<i>_<j>/{xi_x,xi_y,rho_upper,rho_lower}``, ``plots/error/<i>_<j>/{norm,bound}``
  and ``plots/task/<i>/{rho_hat,rho_max,funnel_lower}``: the time series.

Every stream carries a blueprint (``blueprint``): the swarm on the left; on the right, tabs of
per-task funnel plots, per-estimate disagreement plots and per-estimate error plots.
The flags are Rerun's own (``add_rerun_flags``): ``--spawn`` starts a viewer (the one this
Python environment installed, found by ``viewer_executable``), ``--connect [URL]`` streams to
a running one (``--rerun-connect`` where ``--connect`` is Zenoh's), ``--save FILE.rrd`` writes
a file, and ``--serve [PORT]`` serves the stream over gRPC (default port 9876) for a viewer
started elsewhere (``rerun --connect rerun+http://HOST:PORT/proxy``): headless machines and
containers. A viewer that cannot start, or a URL where nothing listens, is a ``ViewerError``
within seconds (``spawn_viewer``, ``check_reachable``), before anything is streamed.
``replay`` sends a recording as columns (``send_columns``), one call per entity and time
series, instead of tick by tick.
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from ..core.errors import FlagError, SwarmError, require
from .scene import goal_regions, uncertainty_radius

TRAIL_EVERY = 10  # ticks between trail updates (a trail is re-sent whole)
FLUSH_TIMEOUT = 10.0  # [s] for the stream's last messages to leave at the end
SERVE_PORT = 9876  # Rerun's own default gRPC port
AGENT_RADIUS, LINK_RADIUS, TRAIL_RADIUS = 0.08, 0.01, 0.02  # [m]
LINK_COLOR = [150, 150, 150]
# A link at a tick at which a fault drops its messages, or delays them (as in scene.py).
LINK_STATE_COLOR = {"up": LINK_COLOR, "cut": [230, 25, 25], "delayed": [240, 165, 0]}


def blueprint(design):
    """The Rerun blueprint a stream opens on: the swarm, the funnels, the observer errors."""
    rrb = require("rerun.blueprint", "viz", "the Rerun view")
    read = sorted(p for p, b in design.bounds.items() if b.used_by)
    tasks = sorted(design.tasks)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="swarm"),
            rrb.Tabs(
                rrb.Grid(*[rrb.TimeSeriesView(origin=f"plots/task/{i}", name=f"phi_{i}")
                           for i in tasks], name="task funnels"),
                rrb.Grid(*[rrb.TimeSeriesView(origin=f"plots/observer/{i}_{j}",
                                              name=f"xi^{i}_{j} in +-rho") for i, j in read],
                         name="observer disagreements"),
                rrb.Grid(*[rrb.TimeSeriesView(origin=f"plots/error/{i}_{j}",
                                              name=f"|x^{i}_{j} - x_{j}| and its bound")
                           for i, j in read], name="estimation errors")),
            column_shares=[2, 3]),
        collapse_panels=True)


MODES = ("spawn", "connect", "save", "serve")


class ViewerError(SwarmError, RuntimeError):
    """A Rerun viewer that cannot start, or a URL where no viewer listens."""


class _RerunMode(argparse.Action):
    """``--spawn``, ``--connect [URL]``, ``--save FILE``, ``--serve [PORT]``: each sets
    ``args.rerun`` to ``[MODE]`` or ``[MODE, VALUE]``, the shape ``parse_rerun_flag`` reads."""

    def __init__(self, option_strings, dest, mode: str, **kwargs):
        self.mode = mode
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, [self.mode] + ([values] if values else []))


def add_rerun_flags(p: argparse.ArgumentParser, connect: str = "--connect",
                    required: bool = False) -> None:
    """Rerun's own flag shapes, one of them at most, into ``args.rerun``.

    ``connect``: the name of the connect flag; ``--rerun-connect`` where ``--connect`` is
    already Zenoh's (``swarm up``, the recorder). ``--rerun MODE [VALUE]`` of earlier
    versions is read too (``legacy_rerun_flag`` rewrites it), but not shown.
    """
    group = p.add_mutually_exclusive_group(required=required)
    group.add_argument("--spawn", dest="rerun", action=_RerunMode, mode="spawn", nargs=0,
                       help="Rerun: start a viewer (the one installed with rerun-sdk) and "
                            "stream to it")
    names = [connect] if connect == "--rerun-connect" else [connect, "--rerun-connect"]
    group.add_argument(*names, dest="rerun", action=_RerunMode, mode="connect", nargs="?",
                       metavar="URL", help="Rerun: stream to a running viewer (default "
                                           f"{viewer_url(SERVE_PORT)})")
    group.add_argument("--save", dest="rerun", action=_RerunMode, mode="save",
                       metavar="FILE.rrd", help="Rerun: write the stream to FILE.rrd")
    group.add_argument("--serve", dest="rerun", action=_RerunMode, mode="serve", nargs="?",
                       metavar="PORT", help="Rerun: serve the stream over gRPC for a viewer "
                                            f"elsewhere (default port {SERVE_PORT})")
    group.add_argument("--rerun", nargs="+", metavar="MODE", help=argparse.SUPPRESS)


def legacy_rerun_flag(argv: list[str]) -> tuple[list[str], str]:
    """``--rerun MODE [VALUE]`` of earlier versions as the flags of today, and a line that
    says so ("" when there was none). Only the values MODE takes are taken: a scenario or
    recording written after them stays a positional (the old nargs="+" swallowed it)."""
    out, notes, k = [], [], 0
    while k < len(argv):
        token = argv[k]
        if token != "--rerun" or k + 1 >= len(argv) or argv[k + 1] not in MODES:
            out.append(token)
            k += 1
            continue
        mode, rest = argv[k + 1], argv[k + 2:]
        takes = (mode == "save" and bool(rest)
                 or mode == "connect" and bool(rest) and "://" in rest[0]
                 or mode == "serve" and bool(rest) and rest[0].isdigit())
        flag = ["--rerun-connect" if mode == "connect" else f"--{mode}"] + rest[:1] * takes
        out += flag
        notes.append(f"--rerun {' '.join([mode] + rest[:1] * takes)} is now "
                     f"{' '.join(flag)}")
        k += 2 + takes
    return out, ("; ".join(notes) + " (--rerun MODE is deprecated)") if notes else ""


def parse_rerun_flag(values: list[str] | None) -> tuple[str, str | None] | None:
    """``args.rerun`` (``[MODE]`` or ``[MODE, VALUE]``) -> (mode, argument); ValueError if
    bad. ``serve`` gets its default port."""
    if not values:
        return None
    require("rerun", "viz", f"--{values[0]}")  # before any process starts, not in the recorder
    mode, rest = values[0], values[1:]
    if mode == "spawn" and not rest:
        return mode, None
    if mode == "connect" and len(rest) <= 1:
        if rest:
            rerun_address(rest[0])  # a URL that cannot be one: named now
        return mode, rest[0] if rest else None
    if mode == "save" and len(rest) == 1 and rest[0].endswith(".rrd"):
        folder = Path(rest[0]).resolve().parent
        if not folder.is_dir() or not os.access(folder, os.W_OK):
            raise FlagError(f"--save {rest[0]}: cannot write there ({folder} is not a "
                             "writable directory)")
        return mode, rest[0]
    if mode == "serve" and len(rest) <= 1:
        if not rest:
            return mode, str(SERVE_PORT)
        if rest[0].isdigit() and 1 <= int(rest[0]) <= 65535:
            return mode, rest[0]
    shown = " ".join([f"--{mode}" if mode in MODES else f"--rerun {mode}", *rest])
    raise FlagError(f"{shown}: expected --spawn, --connect [URL], --save FILE.rrd or "
                     "--serve [PORT] (a port from 1 to 65535)")


def viewer_url(port: int) -> str:
    """Where a viewer on this machine that listens on ``port`` takes a stream."""
    return f"rerun+http://127.0.0.1:{port}/proxy"


def rerun_address(url: str) -> tuple[str, int]:
    """The host and port of a viewer's URL (``rerun+http://HOST:PORT/proxy``); FlagError
    if it is not one."""
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise FlagError(f"--connect {url}: expected a Rerun URL such as "
                         f"{viewer_url(SERVE_PORT)}")
    return parts.hostname, port or (443 if parts.scheme == "rerun+https" else SERVE_PORT)


def listening(host: str, port: int, timeout: float) -> bool:
    """Something accepts TCP connections on host:port within ``timeout`` seconds."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


CONNECT_TIMEOUT = 2.0  # [s] for a viewer's URL to answer (swarm up, the recorder's start)


def check_reachable(url: str | None, timeout: float = CONNECT_TIMEOUT) -> str:
    """The viewer's URL (Rerun's default if None) once something listens there; a
    ViewerError within ``timeout`` seconds if nothing does (Rerun's own sink would wait,
    and buffer, for as long as the stream lasts)."""
    url = url or viewer_url(SERVE_PORT)
    try:
        host, port = rerun_address(url)
    except FlagError as exc:
        raise ViewerError(str(exc)) from None
    if not listening(host, port, timeout):
        raise ViewerError(f"no Rerun viewer at {url}: nothing answered on {host}:{port} "
                          f"within {timeout:g} s; start one with `rerun --port {port}`, or "
                          "stream with --spawn, --save FILE.rrd or --serve instead")
    return url


def viewer_executable() -> str | None:
    """The Rerun viewer this Python environment installed: ``rerun`` beside the running
    interpreter (a venv's bin, on PATH only once activated), else rerun-sdk's own binary,
    else a ``rerun`` on PATH; None if there is none."""
    import shutil
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    try:
        import rerun_cli  # rerun-sdk's package of the viewer's binary
        bundled = Path(rerun_cli.__file__).parent / "rerun"
        if bundled.is_file() and os.access(bundled, os.X_OK):
            return str(bundled)
    except ImportError:
        pass
    return shutil.which("rerun")


VIEWER_START = 15.0  # [s] for a spawned viewer to listen (it loads its GPU stack first)
VIEWER_SETTLE = 1.0  # [s] it must then stay up: it listens before it opens its window
_ESCAPES = re.compile(r"\x1b\[[0-9;]*m")  # the colours of its log
_SOURCE = re.compile(r"os error at \S+:\d+: ")


def spawn_viewer(port: int = SERVE_PORT, log=None, timeout: float = VIEWER_START) -> str:
    """Start a Rerun viewer that listens on 127.0.0.1:``port`` (or take the one that
    listens there already) and return its URL.

    The viewer outlives the caller, as Rerun's own spawn's does: it is the user's window.
    Its output goes to ``log`` (a binary file; by default an unnamed temporary one). A
    viewer that cannot start is a ViewerError, with its last line, within ``timeout`` +
    ``VIEWER_SETTLE`` seconds: none installed, or one that exits (no display) or does not
    listen.
    """
    import tempfile
    url = viewer_url(port)
    if listening("127.0.0.1", port, 0.5):
        return url
    exe = viewer_executable()
    if exe is None:
        raise ViewerError(f"--spawn: no Rerun viewer to start: no `rerun` beside "
                          f"{sys.executable}, none in rerun-sdk and none on PATH; install "
                          "the viz extra, or use --save FILE.rrd or --serve")
    out = log if log is not None else tempfile.TemporaryFile()
    proc = subprocess.Popen([exe, "--port", str(port), "--expect-data-soon"], stdout=out,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, env=dict(os.environ, RERUN_APP_ONLY="true"))
    began, up = time.monotonic(), None
    while proc.poll() is None:
        now = time.monotonic()
        if up is None and listening("127.0.0.1", port, 0.2):
            up = now
        if up is not None and now - up >= VIEWER_SETTLE:
            return url
        if up is None and now - began > timeout:
            proc.kill()
            raise ViewerError(f"--spawn: the Rerun viewer ({exe}) did not listen on port "
                              f"{port} within {timeout:g} s")
        time.sleep(0.05)
    raise ViewerError(f"--spawn: the Rerun viewer ({exe}) exited at once (status "
                      f"{proc.returncode}): {_last_words(out)}; on a machine without a "
                      "display, use --save FILE.rrd or --serve [PORT]")


def _last_words(log) -> str:
    """The line of a viewer's log that says why it ended: its last error, else its last."""
    try:
        log.flush()
        log.seek(0)
        text = log.read().decode("utf-8", "replace")
    except (OSError, ValueError):
        return "no output"
    lines = [_ESCAPES.sub("", line).strip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    errors = [line for line in lines if line.startswith("Error") or " ERROR " in line]
    last = (errors or lines or ["no output"])[-1]
    return _SOURCE.sub("", last).rstrip(".")[:400]  # not where in winit's source it failed


def _abandoned_class():
    """A RecordingStream whose collection does not flush it (see ``RerunSink.close``)."""
    import rerun as rr

    class Abandoned(rr.RecordingStream):
        def __del__(self) -> None:
            pass
    return Abandoned


class RerunSink:
    """Streams ticks of a run to Rerun."""

    def __init__(self, design, mode: str, target: str | None, run: str = "run"):
        rr = require("rerun", "viz", "the Rerun view")
        self.rr = rr
        self.design = design
        self.rec = rr.RecordingStream("swarm-runtime", recording_id=run)
        view = blueprint(design)
        self.url = None
        if mode == "spawn":  # the viewer started here, or a ViewerError before any tick
            self.rec.connect_grpc(spawn_viewer(), default_blueprint=view)
        elif mode == "connect":  # a dead URL: a ViewerError now, not a sink that waits
            self.rec.connect_grpc(check_reachable(target), default_blueprint=view)
        elif mode == "serve":
            assert target is not None  # parse_rerun_flag gives serve its port
            self.url = self.rec.serve_grpc(grpc_port=int(target), default_blueprint=view)
        else:
            self.rec.save(target, default_blueprint=view)
        self.comm = design.scenario.comm_graph()
        self.ids = design.scenario.agent_ids
        self.trails: dict[int, list] = {a: [] for a in self.ids}
        self.used = sorted(p for p, b in design.bounds.items() if b.used_by)
        self._static()

    def _static(self) -> None:
        rr = self.rr
        regions = goal_regions(self.design)
        centers = [c for c, _ in regions]
        radii = [r for _, r in regions]
        if centers:
            self.rec.log("world/targets", rr.Ellipses2D(centers=centers,
                                                        half_sizes=[[r, r] for r in radii],
                                                        colors=[[220, 40, 40]]), static=True)

    def tick(self, k: int, t: float, x: dict, diagnostics: dict,
             links: dict | None = None) -> None:
        """Log tick k: true states ``x`` (agent -> state), agents' diagnostics (agent -> dict
        with "estimates", "xi", "rho_bar", "Gamma_bar") and, given, the links' states at
        the tick (``scene.Scene.link_states``: "up", "cut", "delayed" -> edges)."""
        rr, rec = self.rr, self.rec
        rec.set_time("sim_time", duration=t)
        pos = np.array([x[a][:2] for a in self.ids])
        rec.log("world/agents", rr.Points2D(pos, labels=[str(a) for a in self.ids],
                                            radii=AGENT_RADIUS))
        links = links or {"up": list(self.comm.edges)}
        edges = [(e, LINK_STATE_COLOR[state]) for state, es in links.items() for e in es]
        rec.log("world/comm_graph", rr.LineStrips2D(
            [[x[i][:2], x[j][:2]] for (i, j), _ in edges], colors=[c for _, c in edges],
            radii=LINK_RADIUS))
        for a in self.ids:
            self.trails[a].append(x[a][:2].copy())
        if k % TRAIL_EVERY == 0:
            for a in self.ids:
                rec.log(f"world/trails/{a}", rr.LineStrips2D([np.array(self.trails[a])],
                                                             radii=TRAIL_RADIUS))
        for (i, j) in self.used:
            d = diagnostics.get(i)
            if d is None:
                continue
            est = np.asarray(d["estimates"][j] if j in d["estimates"] else d["estimates"][str(j)])
            xi = np.asarray(d["xi"][j] if j in d["xi"] else d["xi"][str(j)])
            b = self.design.bounds[(i, j)]
            delta, rho = float(b.delta(t)), float(b.rho(t))
            radius = float(uncertainty_radius(delta))
            rec.log(f"world/estimates/{i}_{j}", rr.Ellipses2D(
                centers=[est[:2]], half_sizes=[[radius, radius]], labels=[f"x^{i}_{j}"]))
            base = f"plots/observer/{i}_{j}"
            rec.log(f"{base}/xi_x", rr.Scalars(float(xi[0])))
            rec.log(f"{base}/xi_y", rr.Scalars(float(xi[1])))
            rec.log(f"{base}/rho_upper", rr.Scalars(rho))
            rec.log(f"{base}/rho_lower", rr.Scalars(-rho))
            err = float(np.linalg.norm(est[:2] - x[j][:2]))
            rec.log(f"plots/error/{i}_{j}/norm", rr.Scalars(err))
            rec.log(f"plots/error/{i}_{j}/bound", rr.Scalars(radius))
        for a, task in self.design.tasks.items():
            d = diagnostics.get(a)
            if d is None or d.get("rho_bar") is None:
                continue
            base = f"plots/task/{a}"
            rec.log(f"{base}/rho_hat", rr.Scalars(float(d["rho_bar"])))
            rec.log(f"{base}/rho_max", rr.Scalars(task.rho_max))
            rec.log(f"{base}/funnel_lower", rr.Scalars(task.rho_max - float(d["Gamma_bar"])))

    def send_trace(self, trace) -> None:
        """A whole recorded run (``analyze.Trace``), one ``send_columns`` per entity
        and time series: what ``tick`` logs at each tick, in one go."""
        rr, rec = self.rr, self.rec
        times = np.asarray(trace.times, dtype=float)
        n_ticks, ids = len(times), self.ids

        def send(entity: str, ticks, columns) -> None:
            rec.send_columns(entity, indexes=[rr.TimeColumn("sim_time", duration=times[ticks])],
                             columns=columns)

        def scalars(entity: str, values) -> None:
            values = np.asarray(values, dtype=float)
            ok = np.flatnonzero(np.isfinite(values))  # a tick without the value: a gap
            send(entity, ok, rr.Scalars.columns(scalars=values[ok]))

        every = np.arange(n_ticks)
        pos = np.stack([trace.X[a][:, :2] for a in ids], axis=1)  # (ticks, agents, 2)
        n = len(ids)
        send("world/agents", every, rr.Points2D.columns(
            positions=pos.reshape(-1, 2), labels=[str(a) for a in ids] * n_ticks,
            radii=np.full(n * n_ticks, AGENT_RADIUS)).partition([n] * n_ticks))
        edges = list(self.comm.edges)
        index = {a: k for k, a in enumerate(ids)}
        strips = [pos[k, [index[i], index[j]]] for k in range(n_ticks) for i, j in edges]
        send("world/comm_graph", every, rr.LineStrips2D.columns(
            strips=strips, colors=[LINK_COLOR] * len(strips),
            radii=np.full(len(strips), LINK_RADIUS)).partition([len(edges)] * n_ticks))
        trail_ticks = every[::TRAIL_EVERY]
        for k, a in enumerate(ids):
            send(f"world/trails/{a}", trail_ticks, rr.LineStrips2D.columns(
                strips=[pos[: t + 1, k] for t in trail_ticks],
                radii=np.full(len(trail_ticks), TRAIL_RADIUS)))
        for (i, j) in self.used:
            est = trace.X_hat[(i, j)][:, :2]
            ok = np.flatnonzero(np.all(np.isfinite(est), axis=1))
            b = self.design.bounds[(i, j)]
            delta = np.array([float(b.delta(t)) for t in times])
            rho = np.array([float(b.rho(t)) for t in times])
            radius = uncertainty_radius(delta)
            send(f"world/estimates/{i}_{j}", ok, rr.Ellipses2D.columns(
                centers=est[ok], half_sizes=np.repeat(radius[ok, None], 2, axis=1),
                labels=[f"x^{i}_{j}"] * len(ok)))
            xi = trace.xi[(i, j)]
            base = f"plots/observer/{i}_{j}"
            scalars(f"{base}/xi_x", xi[:, 0])
            scalars(f"{base}/xi_y", xi[:, 1])
            scalars(f"{base}/rho_upper", rho)
            scalars(f"{base}/rho_lower", -rho)
            scalars(f"plots/error/{i}_{j}/norm",
                    np.linalg.norm(est - trace.X[j][:, :2], axis=1))
            scalars(f"plots/error/{i}_{j}/bound", radius)
        for a, task in self.design.tasks.items():
            if a not in trace.rho_hat:
                continue
            base = f"plots/task/{a}"
            scalars(f"{base}/rho_hat", trace.rho_hat[a])
            scalars(f"{base}/rho_max", np.full(n_ticks, task.rho_max))
            scalars(f"{base}/funnel_lower", task.rho_max - trace.Gamma_bar[a])

    def close(self) -> None:
        # Bounded: a viewer closed while the run went on must not hold the recorder's end.
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
        except RuntimeError:
            # The sink cannot take what is left (a full disk under an .rrd). rerun-sdk
            # would wait for it without bound twice more: when the stream is collected
            # (its __del__ disconnects the streams nobody holds, flushing each) and at
            # exit (its handler flushes every sink). Neither runs for this stream.
            self.rr.unregister_shutdown()
            self.rec.__class__ = _abandoned_class()
            raise
        self.rr.disconnect(recording=self.rec)


def replay(path, mode: str, target: str | None, progress=None, serving=None) -> int:
    """Send a recording to Rerun as columns, with the view a live run gets. In serve mode,
    ``serving(url)`` is called once the recording is sent (it returns when the user is done)."""
    from ..runtime import design_file
    from .analysis.replay import build_trace, load_scenario
    from .recording import read_recording

    rec = read_recording(path, progress=progress)
    if progress is not None:
        progress(1.0)  # read to the end (the reader reports every few thousand records)
    s = load_scenario(rec)
    d = design_file.design_for(s, None)
    trace = build_trace(rec, s)
    sink = RerunSink(d, mode, target, run=rec.metadata["scenario"].get("run", "replay"))
    sink.send_trace(trace)
    if sink.url and serving is not None:
        serving(sink.url)
    sink.close()
    return len(trace.times)
