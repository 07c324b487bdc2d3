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

from ...runtime import design_file
from ...core import jsonio, stl
from ...core.scenarios import scenario
from . import figures, page
from .records import (Analysis, BrokenBound, Decision, EstimateAnalysis, FaultAnalysis,
                       LinkAnalysis, TaskAnalysis)
from ..recording import Recording, RecordingError, read_recording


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
            progress=None, formats=None, dpi: int | None = None) -> Analysis:
    """Analyse a recording (``analysis.Analysis``); write report.md, report.html,
    analysis.json and the figures to ``out`` when given.

    ``formats`` are the figures' formats (``figures.FORMATS``; default png), as ``--format``
    gives them (repeated or comma-separated), and ``dpi`` the resolution of a PNG (default
    ``figures.DEFAULT_DPI``). A bad value of either is a ``figures.FigureError``, raised
    before the recording is read."""
    if out is None and (formats or dpi is not None):
        raise figures.FigureError("--format and --dpi are options of the figures, which "
                                  "are written with --out DIR")
    formats = figures.formats_from(formats)
    dpi = figures.validate_dpi(dpi)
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
        ended = next((m.get("ended") for topic, _, m in reversed(rec.messages)
                      if topic == "/recorder/status" and isinstance(m, dict)), None)
        why = f"the recorder says {ended}" if ended else "the recording does not say why"
        rec.end_note = ("the world's Stop is not in the recording: the run did not end "
                        f"({why}); it is recorded to t = {float(times[-1]):.3f} s")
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
        report = replace(report, figures=tuple(draw_figures(trace, d, report, agent, out,
                                                            formats, dpi)))
        (out / "report.md").write_text(markdown(report, agent))
        (out / "analysis.json").write_text(jsonio.dumps(report.to_json()))
    return report


# --- figures: the panels of the paper's Fig. 4 for one agent (figures.py) ----------------

def draw_figures(trace: Trace, d, report: Analysis, agent: int, out: Path,
                 formats=("png",), dpi: int = figures.DEFAULT_DPI) -> list[str]:
    """Write the panels of Fig. 4 for ``agent`` in each format, and report.html with the
    analysis and the panels (as SVG if it is one of the formats, else as PNG); the file
    names of the panels written."""
    panels = figures.draw_panels(trace, d, agent)
    try:
        files = [name for panel in panels for name in figures.save(panel, out, formats, dpi)]
        embed = "svg" if "svg" in formats else "png"
        html = page.html_report(
            replace(report, figures=tuple(files)), agent,
            [(f"{p.stem}.{embed}", p.caption, figures.embedded(p, embed, dpi)) for p in panels])
    finally:
        figures.close(panels)
    (out / "report.html").write_text(html, encoding="utf-8")
    return files


def markdown(report: Analysis, agent: int) -> str:
    rh = page
    lines = [f"# Analysis of {Path(report.recording).name}", "",
             f"Scenario `{report.scenario}`, run `{report.run}`: "
             f"{report.ticks_recorded} ticks recorded, up to t = {report.ends_at_s:.3f} s."]
    if not report.complete:
        lines += ["", f"**The recording is {rh.end_kind(report)}:** {report.end_note}. "
                      "Everything below is computed from what is there."]
    if report.stop_reason and report.stop_reason != "horizon":
        lines += ["", f"**The run was stopped:** {report.stop_reason}"]

    def table(header, rows):
        return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + \
            ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
    lines += ["", f"Verdict: {rh.verdict_text(report)}",
              "", "## Tasks (robustness recomputed from the recorded true states)", ""]
    lines += table(rh.TASK_HEADER, rh.task_rows(report))
    lines += ["", "## Estimates read by tasks", ""]
    lines += table(rh.ESTIMATE_HEADER, rh.estimate_rows(report))
    if rh.other_estimates(report):
        lines += ["", rh.other_estimates(report)]
    lines += ["", "## Links", "", rh.links_summary(report)]
    for l in report.links:
        if l.gaps:
            lines.append(f"- {l.sender} -> {l.receiver}: {l.messages} messages, {l.gaps} gaps, "
                         f"largest data age {l.largest_data_age_ticks} ticks")
    lines += ["", "## Decisions", ""]
    lines += [f"- {d.decision}: {d.reason}" for d in report.decisions] or ["- none"]
    lines += ["", "## Faults", ""]
    if not report.faults:
        lines.append("- none")
    for f in report.faults:
        lines.append(f"- {rh.fault_summary(f)}")
        lines += [f"  - {rh.bound_summary(b)}" for b in f.broken_bounds]
    # Each panel once, as an image a viewer shows (png, or svg); the other files linked.
    shown_as = ".png" if any(f.endswith(".png") for f in report.figures) else ".svg"
    shown = [f for f in report.figures if f.endswith(shown_as)]
    lines += ["", f"## Figures for agent {agent} (the panels of the paper's Fig. 4)", "",
              "All of it on one page, the figures included: [report.html](report.html).", ""]
    lines += [f"![{f}]({f})" for f in shown]
    lines += [f"- [{f}]({f})" for f in report.figures if f not in shown]
    return "\n".join(lines) + "\n"
