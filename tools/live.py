"""Rerun views of a run, live (from the recorder) or offline (``swarm replay``).

What is streamed, with simulation time as the timeline ``sim_time``:

- ``world/agents``: positions, labelled; ``world/trails/<i>``: each agent's path so far;
- ``world/comm_graph``: the communication links between the current positions;
- ``world/targets``: the target regions of the tasks' point predicates;
- ``world/estimates/<i>_<j>``: each estimate a task reads, at x_hat with its uncertainty
  region of radius ||delta(t)|| (the paper's Fig. 4a);
- ``plots/observer/<i>_<j>/{xi_x,xi_y,rho_upper,rho_lower}``, ``plots/error/<i>_<j>/{norm,bound}``
  and ``plots/task/<i>/{rho_hat,rho_max,funnel_lower}``: the time series.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_runtime.errors import require
from tools.scene import goal_regions

TRAIL_EVERY = 10  # ticks between trail updates (a trail is re-sent whole)


def parse_rerun_flag(values: list[str] | None) -> tuple[str, str | None] | None:
    """``--rerun spawn | connect URL | save FILE.rrd`` -> (mode, argument); ValueError if bad."""
    if not values:
        return None
    require("rerun", "viz", "--rerun")  # before any process starts, not in the recorder
    mode, rest = values[0], values[1:]
    if mode == "spawn" and not rest:
        return mode, None
    if mode == "connect" and len(rest) <= 1:
        return mode, rest[0] if rest else None
    if mode == "save" and len(rest) == 1 and rest[0].endswith(".rrd"):
        return mode, rest[0]
    raise ValueError(f"--rerun {' '.join(values)}: expected 'spawn', 'connect [URL]' or "
                     "'save FILE.rrd'")


class RerunSink:
    """Streams ticks of a run to Rerun."""

    def __init__(self, design, mode: str, target: str | None, run: str = "run"):
        rr = require("rerun", "viz", "the Rerun view")
        self.rr = rr
        self.design = design
        self.rec = rr.RecordingStream("swarm-runtime", recording_id=run)
        if mode == "spawn":
            self.rec.spawn()
        elif mode == "connect":
            self.rec.connect_grpc(target) if target else self.rec.connect_grpc()
        else:
            self.rec.save(target)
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

    def tick(self, k: int, t: float, x: dict, diagnostics: dict) -> None:
        """Log tick k: true states ``x`` (agent -> state), agents' diagnostics (agent -> dict
        with "estimates", "xi", "rho_bar", "Gamma_bar")."""
        rr, rec = self.rr, self.rec
        rec.set_time("sim_time", duration=t)
        pos = np.array([x[a][:2] for a in self.ids])
        rec.log("world/agents", rr.Points2D(pos, labels=[str(a) for a in self.ids], radii=0.08))
        rec.log("world/comm_graph", rr.LineStrips2D(
            [[x[i][:2], x[j][:2]] for i, j in self.comm.edges], colors=[[150, 150, 150]],
            radii=0.01))
        for a in self.ids:
            self.trails[a].append(x[a][:2].copy())
        if k % TRAIL_EVERY == 0:
            for a in self.ids:
                rec.log(f"world/trails/{a}", rr.LineStrips2D([np.array(self.trails[a])],
                                                             radii=0.02))
        for (i, j) in self.used:
            d = diagnostics.get(i)
            if d is None:
                continue
            est = np.asarray(d["estimates"][j] if j in d["estimates"] else d["estimates"][str(j)])
            xi = np.asarray(d["xi"][j] if j in d["xi"] else d["xi"][str(j)])
            b = self.design.bounds[(i, j)]
            delta, rho = float(b.delta(t)), float(b.rho(t))
            radius = math.sqrt(2) * delta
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

    def close(self) -> None:
        self.rec.flush()
        self.rr.disconnect(recording=self.rec)


def replay(path, mode: str, target: str | None, progress=None) -> int:
    """Stream a recording to Rerun the same way the recorder streams a live run."""
    from swarm_runtime import design as designs
    from tools.analyze import build_trace, load_scenario
    from tools.recording import read_recording

    rec = read_recording(path, progress=progress)
    s = load_scenario(rec)
    d = designs.design(s)
    trace = build_trace(rec, s)
    sink = RerunSink(d, mode, target, run=rec.metadata["scenario"].get("run", "replay"))
    for k, t in enumerate(trace.times):
        x = {a: trace.X[a][k] for a in trace.ids}
        diags = {}
        for (i, j), values in trace.X_hat.items():
            entry = diags.setdefault(i, {"estimates": {}, "xi": {}})
            entry["estimates"][j] = values[k]
            entry["xi"][j] = trace.xi[(i, j)][k]
        for a in trace.rho_hat:
            diags.setdefault(a, {"estimates": {}, "xi": {}})
            diags[a]["rho_bar"] = trace.rho_hat[a][k]
            diags[a]["Gamma_bar"] = trace.Gamma_bar[a][k]
        sink.tick(k, float(t), x, diags)
    sink.close()
    return len(trace.times)
