"""``swarm analyze RECORDING.mcap``: what a recording says, from the recording alone.

The scenario and its design come from the recording's metadata. The robustness of
every task is computed here from the recorded true states (the world's observations),
not taken from what the agents reported; the estimation errors are the agents' recorded
estimates against the recorded true states, against delta from the design. A truncated
recording is analysed up to its last complete tick, and the report says where it ends.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..runtime import design_file
from ..core import jsonio, scenario, stl
from ..core.errors import require
from .analysis import (Analysis, BrokenBound, Decision, EstimateAnalysis, FaultAnalysis,
                       LinkAnalysis, TaskAnalysis)
from .recording import Recording, RecordingError, read_recording
from .scene import goal_regions, uncertainty_radius


@dataclass
class Trace:
    """The arrays a recording holds, tick by tick (ticks 0..K-1 complete)."""

    times: np.ndarray
    ids: tuple[int, ...]
    X: dict[int, np.ndarray]                 # agent -> (K, n)
    X_hat: dict[tuple[int, int], np.ndarray]  # (estimator, target) -> (K, n), NaN where missing
    xi: dict[tuple[int, int], np.ndarray]
    rho_hat: dict[int, np.ndarray]           # task agent -> (K,)
    Gamma_bar: dict[int, np.ndarray]
    e_task: dict[int, np.ndarray]
    neighbour_ticks: dict[int, set]          # sender -> ticks of its recorded neighbour messages
    held: dict = field(default_factory=dict)  # (sender, receiver) -> ticks it used a held message
    fault_events: list = field(default_factory=list)  # (tick, phase, description)
    stop_reason: str | None = None
    notes: list[str] = field(default_factory=list)


def _longest_run(ticks) -> int:
    """Longest run of consecutive ticks: how old a held message got."""
    best = run = 0
    previous = None
    for k in sorted(ticks):
        run = run + 1 if previous is not None and k == previous + 1 else 1
        best = max(best, run)
        previous = k
    return best


def fault_report(trace: Trace, estimates, tasks, d) -> tuple[FaultAnalysis, ...]:
    """Per fault: what broke while it lasted or after, and whether it recovered."""
    times = trace.times
    starts = {}
    out = []
    for tick, phase, text in trace.fault_events:
        if phase == "start":
            starts[text] = tick
            continue
        start = starts.pop(text, None)
        if start is None:
            continue
        t0, t1 = start * d.scenario.tick, tick * d.scenario.tick
        broken = []
        for e in estimates:
            err = np.array([_nanmax(r) for r in np.abs(
                trace.X_hat[(e.estimator, e.target)] - trace.X[e.target])])
            ratio = err / d.bounds[(e.estimator, e.target)].delta(times)
            bad = np.nonzero((ratio >= 1.0) & (times >= t0 - 1e-9))[0]
            if bad.size:
                last = float(times[bad[-1]])
                broken.append(BrokenBound(
                    estimate=f"x^{e.estimator}_{e.target}", used_by=e.used_by,
                    first_s=float(times[bad[0]]), last_s=last,
                    recovered=bool(last < times[-1] - 1e-9),
                    max_error_over_delta=float(np.nanmax(ratio[bad]))))
        out.append(FaultAnalysis(
            fault=text, start_s=t0, heal_s=t1, broken_bounds=tuple(broken),
            tasks_broken=tuple(t.agent for t in tasks if t.window_recorded and not t.satisfied),
            recovered=all(b.recovered for b in broken)))
    for text, start in starts.items():
        out.append(FaultAnalysis(fault=text, start_s=start * d.scenario.tick, heal_s=None,
                                 broken_bounds=(), tasks_broken=(), recovered=False,
                                 note="the recording ends before the heal"))
    return tuple(out)


def _nanmax(values) -> float:
    """Largest finite-or-inf value, NaN when nothing was recorded (no warning)."""
    values = np.asarray(values, dtype=float)
    return float(np.nanmax(values)) if np.any(~np.isnan(values)) else float("nan")


def load_scenario(rec: Recording):
    """The run's effective scenario, from the recording's own metadata."""
    meta = rec.metadata["scenario"]
    try:
        s = scenario.loads(meta["toml"], source=f"{rec.path} metadata")
        overrides = json.loads(meta.get("overrides", "{}"))
        if overrides:
            # Recordings of older versions name no integrator (as their verdicts read).
            s = s.replace(**{"integrator": scenario.OLDER_INTEGRATOR, **overrides})
            scenario.validate(s)
    except (ValueError, TypeError) as exc:  # ScenarioError is a ValueError
        # A byte changed on disk inside the metadata is damage, not a bad scenario.
        raise RecordingError(f"{rec.path}: the scenario in its metadata is damaged ({exc})") \
            from None
    return s


def build_trace(rec: Recording, s) -> Trace:
    ids = s.agent_ids
    dims = {a.id: a.n for a in s.agents}
    states: dict[int, dict[int, np.ndarray]] = defaultdict(dict)
    diags: dict[int, dict[int, dict]] = defaultdict(dict)
    neighbour_ticks: dict[int, set] = defaultdict(set)
    stop = None
    unreadable = 0
    fault_events = []
    for _, _, msg in rec.messages:
        kind = msg.get("type") if isinstance(msg, dict) else None
        try:
            if kind == "Observation":
                own = np.asarray(msg["own"], dtype=float)
                if msg["agent"] in dims and own.shape[0] >= dims[msg["agent"]]:
                    states[int(msg["tick"])][msg["agent"]] = own
                else:
                    unreadable += 1
            elif kind == "ControlMessage":
                diag = msg["diagnostics"]
                if not (isinstance(diag, dict) and isinstance(diag.get("estimates"), dict)
                        and isinstance(diag.get("xi"), dict)):
                    raise ValueError("diagnostics")
                diags[int(msg["tick"])][msg["sender"]] = diag
            elif kind == "NeighbourMessage":
                neighbour_ticks[msg["sender"]].add(int(msg["tick"]))
            elif kind == "Stop":
                stop = str(msg["reason"])
            elif kind == "FaultEvent":
                fault_events.append((int(msg["tick"]), str(msg["phase"]), str(msg["description"])))
        except (KeyError, TypeError, ValueError):
            unreadable += 1  # a recorded message altered on disk: counted, not trusted
    K = 0
    while len(states.get(K, {})) == len(ids):
        K += 1
    notes = []
    if K == 0:
        raise RecordingError(f"{rec.path}: no complete tick (every agent's state) recorded")
    times = np.arange(K) * s.tick
    X = {a: np.array([np.asarray(states[k][a], float)[: dims[a]] for k in range(K)]) for a in ids}
    d = design_file.design_for(s, None)  # the design cache: designed once per scenario
    pairs = sorted(d.bounds)
    X_hat = {p: np.full((K, dims[p[1]]), np.nan) for p in pairs}
    xi = {p: np.full((K, dims[p[1]]), np.nan) for p in pairs}
    task_agents = sorted(d.tasks)
    rho_hat = {a: np.full(K, np.nan) for a in task_agents}
    Gamma_bar = {a: np.full(K, np.nan) for a in task_agents}
    e_task = {a: np.full(K, np.nan) for a in task_agents}
    missing_diag = 0
    held: dict = {}
    for k in range(K):
        for agent in ids:
            dg = diags.get(k, {}).get(agent)
            if dg is None:
                missing_diag += 1
                continue
            try:
                for target, value in dg["estimates"].items():
                    X_hat[(agent, int(target))][k] = value
                for target, value in dg["xi"].items():
                    xi[(agent, int(target))][k] = value
                for sender, age in (dg.get("ages") or {}).items():
                    if isinstance(age, int) and age > 0:
                        held.setdefault((int(sender), agent), []).append(k)
            except (KeyError, TypeError, ValueError):
                unreadable += 1
                continue
            if agent in rho_hat:
                for name, store in (("rho_bar", rho_hat), ("Gamma_bar", Gamma_bar),
                                    ("e_task", e_task)):
                    v = dg.get(name)
                    store[agent][k] = v if isinstance(v, (int, float)) else np.nan
    if missing_diag:
        notes.append(f"{missing_diag} agent-ticks have no recorded input (diagnostics)")
    if unreadable:
        notes.append(f"{unreadable} recorded messages were unreadable and skipped")
    return Trace(times, ids, X, X_hat, xi, rho_hat, Gamma_bar, e_task, dict(neighbour_ticks),
                 held, sorted(fault_events), stop, notes)


def analyze(path: str | Path, out: str | Path | None = None, agent: int | None = None,
            progress=None) -> Analysis:
    """Analyse a recording (``analysis.Analysis``); write report.md, analysis.json and the
    figures to ``out`` when given."""
    if out is not None:  # before the reading, which takes a while on a long run
        Path(out).mkdir(parents=True, exist_ok=True)
    rec = read_recording(path, progress=progress)
    s = load_scenario(rec)
    d = design_file.design_for(s, None)  # the design cache: designed once per scenario
    trace = build_trace(rec, s)
    if agent is None:  # the paper's Fig. 4 shows agent 2
        agent = 2 if 2 in s.agent_ids else min(s.agent_ids)
    if agent not in s.agent_ids:
        raise RecordingError(f"--agent {agent}: the recording has agents {list(s.agent_ids)}")
    times = trace.times
    K = len(times)
    if rec.complete and trace.stop_reason is None:  # a whole file of a run that never ended
        rec.complete = False
        rec.end_note = ("the world's Stop is not in the recording: the run did not end "
                        f"(the world was killed?); it is recorded to t = {float(times[-1]):.3f} s")
    tasks = []
    states_at = lambda k: {a: trace.X[a][k] for a in trace.ids}  # noqa: E731
    true_rho = {a: np.array([stl.robustness(stl.non_temporal(t.formula), states_at(k))
                             for k in range(K)]) for a, t in d.tasks.items()}
    for a, task in sorted(d.tasks.items()):
        lo, hi = task.window
        mask = (times >= lo - 1e-9) & (times <= hi + 1e-9)
        reached = bool(times[-1] >= hi - 1e-9)
        least = float(true_rho[a][mask].min()) if mask.any() else float("nan")
        tasks.append(TaskAnalysis(agent=a, formula=stl.format_formula(task.formula),
                                  **d.task_origin(a), window=(lo, hi), window_recorded=reached,
                                  least_robustness=least,
                                  satisfied=bool(reached and mask.any() and least > 0)))

    estimates = []
    for (j, target), b in sorted(d.bounds.items()):
        err = np.abs(trace.X_hat[(j, target)] - trace.X[target])
        ratio = np.array([_nanmax(row) for row in err]) / b.delta(times)
        xi_ratio = np.array([_nanmax(row) for row in np.abs(trace.xi[(j, target)])]) / b.rho(times)
        broke = np.nonzero(ratio >= 1.0)[0]
        broke_xi = np.nonzero(xi_ratio >= 1.0)[0]
        estimates.append(EstimateAnalysis(
            estimator=j, target=target, used_by=tuple(b.used_by),
            max_error_over_delta=_nanmax(ratio),
            first_break_s=float(times[broke[0]]) if broke.size else None,
            max_xi_over_rho=_nanmax(xi_ratio),
            first_xi_break_s=float(times[broke_xi[0]]) if broke_xi.size else None))

    comm = s.comm_graph()
    links = []
    for j in sorted(comm.nodes):
        got = trace.neighbour_ticks.get(j, set())
        age = 0
        last = -1
        for k in range(K):
            if k in got:
                last = k
            age = max(age, k - last)
        for i in sorted(comm.neighbors(j)):
            held_ticks = trace.held.get((j, i), [])
            delivered = len([k for k in got if k < K])
            links.append(LinkAnalysis(sender=j, receiver=i, messages=delivered,
                                      gaps=K - delivered, held_ticks=len(held_ticks),
                                      largest_data_age_ticks=max(age, _longest_run(held_ticks))))
    decisions: tuple[Decision, ...] = ()
    if trace.stop_reason and trace.stop_reason != "horizon":
        decisions = (Decision("stop", trace.stop_reason),)
    report = Analysis(recording=str(path), scenario=s.name,
                      run=rec.metadata["scenario"].get("run"), complete=rec.complete,
                      ticks_recorded=K, ends_at_s=float(times[-1]), end_note=rec.end_note,
                      stop_reason=trace.stop_reason, notes=tuple(trace.notes),
                      tasks=tuple(tasks), estimates=tuple(estimates), links=tuple(links),
                      decisions=decisions, faults=fault_report(trace, estimates, tasks, d))
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        report = replace(report, figures=tuple(draw_figures(trace, d, s, agent, out, true_rho)))
        (out / "report.md").write_text(markdown(report, agent))
        (out / "analysis.json").write_text(jsonio.dumps(report.to_json()))
    return report


# --- figures: the panels of the paper's Fig. 4 for one agent ----------------------------

def _used_estimates(d, agent: int) -> list[int]:
    task = d.tasks.get(agent)
    if task is not None and task.estimated:
        return list(task.estimated)
    return sorted(t for (j, t) in d.bounds if j == agent)[:3]


def _legend_or_none(ax, targets, agent: int) -> None:
    if targets:
        ax.legend(fontsize=7)
    else:  # a robot alone, or one whose task reads no estimate
        ax.text(0.5, 0.5, f"agent {agent} estimates no other agent", ha="center",
                va="center", transform=ax.transAxes)


def draw_figures(trace: Trace, d, s, agent: int, out: Path, true_rho) -> list[str]:
    matplotlib = require("matplotlib", "analysis", "the analysis report's figures")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    times = trace.times
    targets = _used_estimates(d, agent)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    files = []

    # (a) trajectories, estimates and their uncertainty regions, target regions
    fig, ax = plt.subplots(figsize=(7, 7))
    for a in trace.ids:
        p = trace.X[a]
        ax.plot(p[:, 0], p[:, 1], color="0.6", lw=0.8)
        ax.plot(p[0, 0], p[0, 1], "x", color="0.3", ms=5)
        ax.plot(p[-1, 0], p[-1, 1], "o", color="0.3", ms=3)
        # The ignore: matplotlib's stubs take a point as a tuple only; it takes any pair.
        ax.annotate(str(a), p[-1, :2], fontsize=7, xytext=(3, 3),  # type: ignore[arg-type]
                    textcoords="offset points")
    for centre, radius in goal_regions(d):
        ax.add_patch(plt.Circle(centre, radius, color="red", fill=False, lw=1.2))
    marks = np.linspace(0, len(times) - 1, 6).astype(int)
    for n, target in enumerate(targets):
        est = trace.X_hat[(agent, target)]
        col = colors[(n + 1) % len(colors)]
        ax.plot(est[:, 0], est[:, 1], "--", color=col, lw=1.2,
                label=f"x_hat^{agent}_{target} (estimate of {target} by {agent})")
        delta = d.bounds[(agent, target)].delta
        for k in marks:
            if np.isfinite(est[k, 0]):  # the ignore: as for annotate above
                ax.add_patch(plt.Circle(est[k, :2],  # type: ignore[arg-type]
                                        float(uncertainty_radius(delta(times[k]))),
                                        color=col, alpha=0.15))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"(a) trajectories; estimates by agent {agent} "
                 "with regions of radius ||delta(t)||")
    if ax.get_legend_handles_labels()[0]:  # one robot with no estimates draws none
        ax.legend(fontsize=7, loc="best")
    files.append(_save(fig, out, "fig2a_trajectories.png"))

    # (b) disagreement components against +-rho
    fig, ax = plt.subplots(figsize=(8, 4))
    for n, target in enumerate(targets):
        col = colors[(n + 1) % len(colors)]
        xi = trace.xi[(agent, target)]
        rho = d.bounds[(agent, target)].rho(times)
        for comp, style in zip(range(min(2, xi.shape[1])), ("-", ":")):
            ax.plot(times, xi[:, comp], style, color=col, lw=1,
                    label=f"xi_{target}^{agent} component {comp + 1}")
        ax.plot(times, rho, "--", color=col, lw=1)
        ax.plot(times, -rho, "--", color=col, lw=1)
    ax.set_xlabel("t [s]")
    ax.set_title(f"(b) disagreement on agent {agent}'s estimates; dashed: +-rho")
    _legend_or_none(ax, targets, agent)
    files.append(_save(fig, out, "fig2b_disagreement.png"))

    # (c) estimation error norm against its bound
    fig, ax = plt.subplots(figsize=(8, 4))
    for n, target in enumerate(targets):
        col = colors[(n + 1) % len(colors)]
        err = trace.X_hat[(agent, target)][:, :2] - trace.X[target][:, :2]
        ax.plot(times, np.linalg.norm(err, axis=1), color=col, label=f"||p~^{agent}_{target}||")
        ax.plot(times, uncertainty_radius(d.bounds[(agent, target)].delta(times)), "--", color=col,
                label=f"sqrt(2) delta^{agent}_{target}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m]")
    ax.set_title(f"(c) norm of agent {agent}'s position estimation errors and their bound")
    _legend_or_none(ax, targets, agent)
    files.append(_save(fig, out, "fig2c_error_norm.png"))

    # (d) estimated robustness inside its funnel
    fig, ax = plt.subplots(figsize=(8, 4))
    task = d.tasks.get(agent)
    if task is not None:
        gb = np.array([d.Gamma_bar(agent, t) for t in times])
        ax.plot(times, trace.rho_hat[agent], color=colors[0], label="estimated robustness rho_hat")
        ax.axhline(task.rho_max, ls="--", color="k", lw=1, label="rho_max")
        ax.plot(times, task.rho_max - gb, "--", color="0.4", lw=1, label="rho_max - Gamma_bar")
        ax.axvspan(*task.window, color="green", alpha=0.08, label="task window")
    ax.set_xlabel("t [s]")
    ax.set_title(f"(d) estimated robustness of phi_{agent} in its funnel")
    ax.legend(fontsize=7)
    files.append(_save(fig, out, "fig2d_estimated_robustness.png"))

    # (e) true robustness of each conjunct
    fig, ax = plt.subplots(figsize=(8, 4))
    if task is not None:
        for n, c in enumerate(task.conjuncts):
            values = [stl.predicate_value(c.predicate, {a: trace.X[a][k] for a in trace.ids})
                      for k in range(len(times))]
            ax.plot(times, values, color=colors[n % len(colors)],
                    label=stl.format_formula(c.predicate))
        ax.axhline(0, color="k", lw=0.8)
        ax.axvspan(*task.window, color="green", alpha=0.08, label="task window")
    ax.set_xlabel("t [s]")
    ax.set_title(f"(e) robustness of the conjuncts of phi_{agent} at the true states")
    ax.legend(fontsize=7)
    files.append(_save(fig, out, "fig2e_true_robustness.png"))
    return files


def _save(fig, out: Path, name: str) -> str:
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return name


def markdown(report: Analysis, agent: int) -> str:
    lines = [f"# Analysis of {Path(report.recording).name}", "",
             f"Scenario `{report.scenario}`, run `{report.run}`: "
             f"{report.ticks_recorded} ticks recorded, up to t = {report.ends_at_s:.3f} s."]
    if not report.complete:
        what = ("damaged" if "damaged" in report.end_note else
                "incomplete" if "Stop is not" in report.end_note else "truncated")
        lines += ["", f"**The recording is {what}:** {report.end_note}. "
                      "Everything below is computed from what is there."]
    if report.stop_reason and report.stop_reason != "horizon":
        lines += ["", f"**The run was stopped:** {report.stop_reason}"]
    verdict = "every task satisfied and every bound held" if report.ok else "FAILED"
    lines += ["", f"Verdict: {verdict}",
              "", "## Tasks (robustness recomputed from the recorded true states)", "",
              "| task | window | least robustness in the window | satisfied |", "|---|---|---|---|"]
    for t in report.tasks:
        least = "not reached" if not t.window_recorded else f"{t.least_robustness:.4f}"
        lines.append(f"| phi_{t.agent} | [{t.window[0]:g}, {t.window[1]:g}] | {least} | "
                     f"{'yes' if t.satisfied else 'NO'} |")
    lines += ["", "## Estimates read by tasks", "",
              "| estimate | used by | max abs(x~)/delta | first break "
              "| max abs(xi)/rho | first break |",
              "|---|---|---|---|---|---|"]
    for e in report.estimates:
        if e.used_by:
            lines.append(f"| x^{e.estimator}_{e.target} "
                         f"| phi_{','.join(map(str, e.used_by))} | "
                         f"{e.max_error_over_delta:.4f} | {e.first_break_s or '-'} | "
                         f"{e.max_xi_over_rho:.4f} | {e.first_xi_break_s or '-'} |")
    others = [e for e in report.estimates if not e.used_by]
    if others:
        worst = max(others, key=lambda e: e.max_error_over_delta)
        lines += ["", f"The other {len(others)} estimates: largest abs(x~)/delta "
                      f"{worst.max_error_over_delta:.4f} "
                      f"(x^{worst.estimator}_{worst.target})."]
    gaps = [l for l in report.links if l.gaps]
    lines += ["", "## Links", "", f"{len(report.links)} directed links; "
              + (f"{len(gaps)} with gaps." if gaps else "no gaps, largest data age 0 ticks.")]
    for l in gaps:
        lines.append(f"- {l.sender} -> {l.receiver}: {l.messages} messages, {l.gaps} gaps, "
                     f"largest data age {l.largest_data_age_ticks} ticks")
    lines += ["", "## Decisions", ""]
    lines += [f"- {d.decision}: {d.reason}" for d in report.decisions] or ["- none"]
    lines += ["", "## Faults", ""]
    if not report.faults:
        lines.append("- none")
    for f in report.faults:
        heal = f"healed at {f.heal_s:g} s" if f.heal_s is not None else "not healed"
        lines.append(f"- {f.fault} ({heal}): "
                     + (f"{len(f.broken_bounds)} estimation bounds broken; "
                        + ("all held again after the heal" if f.recovered
                           else "NOT all recovered")
                        if f.broken_bounds else "no bound broken")
                     + (f"; tasks broken: {list(f.tasks_broken)}" if f.tasks_broken else
                        "; every task still satisfied"))
        for b in f.broken_bounds:
            readers = (" (read by phi_" + ",".join(map(str, b.used_by)) + ")"
                       if b.used_by else "")
            lines.append(f"  - {b.estimate}{readers}: "
                         f"abs(x~)/delta up to {b.max_error_over_delta:.3f} "
                         f"between {b.first_s:.2f} s and {b.last_s:.2f} s; "
                         f"{'recovered' if b.recovered else 'not recovered'}")
    lines += ["", f"## Figures for agent {agent} (the panels of the paper's Fig. 4)", ""]
    lines += [f"![{f}]({f})" for f in report.figures]
    return "\n".join(lines) + "\n"
