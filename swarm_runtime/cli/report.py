"""What the ``swarm`` command prints: the graph report, the design, a run's verdict, the
bench figures and a recording's analysis, as text (``--json`` prints the dicts as they are).

The commands (``commands.py``) parse, compute and dispatch; the functions here only shape a
report and print it to stdout.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..core.verdict import Verdict

if TYPE_CHECKING:
    from ..tools.analysis.records import Analysis


def table(header: list[str], rows: list[list[str]], align: str, gap: int = 2) -> list[str]:
    """A text table: each column as wide as its widest cell, header included, so that it
    lines up for ids and values of any width (``phi_7`` beside ``phi_128``).

    ``align``: one character a column, ``<`` (text) or ``>`` (numbers). The last column
    is not padded: no trailing spaces. Returns the lines, the header first.

    >>> for line in table(["task", "least"], [["phi_1", "5.3"], ["phi_16", "63.59"]], "<>"):
    ...     print(line)
    task    least
    phi_1     5.3
    phi_16  63.59
    """
    cells = [header, *rows]
    widths = [max(len(r[c]) for r in cells) for c in range(len(header))]
    lines = []
    for r in cells:
        padded = [f"{v:{a}{w}}" for v, a, w in zip(r, align, widths)]
        lines.append((" " * gap).join(padded).rstrip())
    return lines


def _print_table(header: list[str], rows: list[list[str]], align: str) -> None:
    print("\n".join(table(header, rows, align)))


# --- graph ---------------------------------------------------------------------------

def graph_report(s) -> dict:
    """``swarm graph``: k-hop sets, M_i, clusters and the cluster graph of scenario ``s``."""
    from ..core import graph as graphs
    comm, tasks = s.comm_graph(), s.task_graph()
    k = s.k_value
    parts = graphs.clusters(comm, tasks)
    cg = graphs.cluster_graph(parts, tasks)
    mats = {i: graphs.khop_matrices(comm, i, k, s.relay) for i in s.agent_ids}
    return {
        "scenario": s.name,
        "k": k,
        "k_minimal": graphs.minimal_k(comm, tasks),
        "relay": s.relay,
        "khop": {str(i): sorted(graphs.khop_neighbours(comm, i, k)) for i in s.agent_ids},
        "estimators": {str(i): list(m.order) for i, m in mats.items()},
        "task_edges": [list(e) for e in sorted(tasks.edges)],
        "estimated_task_pairs": [list(p) for p in graphs.estimated_task_pairs(comm, tasks)],
        "clusters": [list(c) for c in parts],
        "cluster_edges": [list(e) for e in sorted(cg.edges)],
        "leaf_clusters": graphs.leaf_clusters(cg),
        "root_clusters": graphs.root_clusters(cg),
        # An agent with no k-hop neighbour has an empty M_i: null, not Infinity (not JSON).
        "m_min_eigenvalue": {str(i): (m.min_eigenvalue() if m.order else None)
                             for i, m in mats.items()},
    }


def print_graph(report: dict) -> None:
    """``swarm graph`` as text."""
    print(f"{report['scenario']}: k = {report['k']} "
          f"(Corollary 1 needs k >= {report['k_minimal']}), "
          f"{'relay of true states (Assumption 3)' if report['relay'] else 'no relay (Remark 3)'}")
    _print_table(["agent", "k-hop neighbours", "lambda_min(M_i)"],
                 [[i, str(hop), "-" if (lam := report["m_min_eigenvalue"][i]) is None
                   else f"{lam:.4f}"] for i, hop in report["khop"].items()], "><>")
    names = [f"C{n + 1}={{{', '.join(map(str, c))}}}" for n, c in enumerate(report["clusters"])]
    print("clusters:", " ".join(names))
    print("cluster edges:", " ".join(f"(C{a + 1},C{b + 1})" for a, b in report["cluster_edges"]))
    print("leaf clusters:", " ".join(f"C{c + 1}" for c in report["leaf_clusters"]),
          " root clusters:", " ".join(f"C{c + 1}" for c in report["root_clusters"]))
    print("estimated task pairs (i estimates j):",
          " ".join(f"{i}->{j}" for i, j in report["estimated_task_pairs"]))


# --- design --------------------------------------------------------------------------

def design_status(d) -> str:
    """A design's outcome in a few words."""
    if d.certified:
        return "certified"
    if d.ok:
        return f"designed on {len(d.caveats())} caveat(s), not certified"
    return f"refused ({len(d.failures())} condition(s) failed)"


def print_repair(r, out: str) -> None:
    """``swarm design FILE --repair OUT`` as text: the changes, and the repaired design."""
    from ..core.design import repair as repairs
    if r.changed:
        print(f"\n{len(r.edits) + len(r.parameters)} change(s), found in {r.seconds:.1f} s over "
              f"{r.designs} designs:")
        _print_table(["task (change)", "before", "after", "relative change", "unblocked"],
                     repairs.table(r), "<<<><")
    if r.certified:
        print(f"\nrepaired: {out} is certified as written; `swarm design {out}` shows its "
              "design")
        return
    print(f"\nno repair certifies {r.given.scenario.name} within the changes tried "
          f"({r.designs} designs, {r.seconds:.1f} s)"
          + (f"; {out} holds the best found, {r.design.status}" if r.changed else "") + ".")
    for c in (r.design.failures() + r.design.caveats())[:5]:
        print(f"  still binding: {c.condition} for {c.subject}: {(c.caveat or c.detail)[:300]}")


def print_design(d) -> None:
    """``swarm design`` as text: the bounds, the funnels, what the design added, the tick,
    and every failed condition."""
    from ..core import design as designs
    from ..core.design.tick import speed_reason
    print(f"{d.scenario.name}: k = {d.k}, eta = {d.eta}")
    print("\nobserver bounds of the estimates that tasks read "
          "(delta bounds |x~|, rho bounds |xi|; v(t) = (v0 - vinf) e^-lt + vinf)")
    _print_table(["estimate", "used by", "delta(0)", "delta(inf)", "rho(0)", "rho(inf)", "l"],
                 [[f"x^{b.estimator}_{b.target}", "phi_" + ",".join(map(str, b.used_by)),
                   f"{b.delta.v0:.4g}", f"{b.delta.vinf:.4g}", f"{b.rho.v0:.4g}",
                   f"{b.rho.vinf:.4g}", f"{b.rho.l:.3g}"]
                  for b in sorted(d.bounds.values(), key=lambda b: (b.estimator, b.target))
                  if b.used_by], "<<>>>>>")
    unused = [b for b in d.bounds.values() if not b.used_by]
    if unused:
        print(f"({len(unused)} more estimates run for the relay of the observer; "
              f"least rho(inf) {min(b.rho.vinf for b in unused):.4g})")
    print("\ntask funnels (per conjunct: gamma0, gamma_inf, l)")
    _print_table(["task", "rho_max", "rho_opt", "rho_hat(0)", "estimates", "funnels"],
                 [[f"phi_{t.agent}", f"{t.rho_max:.4g}", f"{t.rho_opt:.4g}",
                   f"{t.rho_init:.4g}", str(list(t.estimated)) if t.estimated else "-",
                   "[" + "; ".join(f"{c.gamma.v0:.4g}, {c.gamma.vinf:.4g}, {c.gamma.l:.3g}"
                                   for c in t.conjuncts) + "]"]
                  for t in sorted(d.tasks.values(), key=lambda t: t.agent)], "<>>><<")
    for m, a in sorted(d.anchors.items()):
        print(f"phi_{m} is added by the design (psi^Bound, Remark 9): agent {m} has no task, and "
              f"{', '.join(f'phi_{i}' for i in a.readers)} read(s) it through estimates, so "
              f"no law would bound where it drifts: {a.text}")
    for m, n in sorted(d.tightened.items()):
        print(f"phi_{m}'s goal region is narrowed by the design, so that "
              f"{', '.join(f'phi_{i}' for i in n.readers)} can keep up wherever agent {m} is "
              f"inside it (the new task implies the old): {n.before}  ->  {n.after}")
    if d.chosen:
        print("free parameters chosen by the design (design.choose, over "
              f"{d.chosen_tried} designs): " + ", ".join(
                  f"{name} {a:g} -> {b:g}" for name, (a, b) in sorted(d.chosen.items())))
    elif d.chosen_tried:
        print(f"free parameters: {d.chosen_tried} other choices designed, none better than "
              "the values given")
    if d.lowered:
        print(f"rho_max lowered by the design to {min(d.lowered.values()):g} of the way from "
              f"max(rho_hat(0), 0) to rho_opt (not {d.scenario.design.rho_max_position:g}) for "
              f"{', '.join(f'phi_{i}' for i in sorted(d.lowered))}: at "
              f"{d.scenario.design.rho_max_position:g}, the worst-case Step C check refused their "
              "cluster(s), since wherever the agents they estimate may be they must reach "
              "rho_max - 0.9 Gamma_bar, a level that falls with rho_max")
    ratios, initial = d.admissible_ratio, designs.admissible_ratios(d, initial=True)
    if ratios:
        print(f"\nProposition 1: eq. (14) admits {min(initial.values()):.3g}x to "
              f"{max(initial.values()):.3g}x the rho that eq. (15) admits on the uniform "
              f"delta(0) = {d.scenario.design.delta0:g}, and {min(ratios.values()):.3g}x to "
              f"{max(ratios.values()):.3g}x on the designed delta(0), which is already fitted "
              "to eq. (14) with equality")
    tick = d.scenario.tick
    lowered = (f" (the scenario asks {d.requested_tick * 1e3:g} ms; lowered)"
               if d.requested_tick else "")
    binding = ""
    if d.tick_binding:
        j, target, comp, t, level = d.tick_binding
        binding = f", tightest for x^{j}_{target}[{comp}] at t = {t:.3f} s, |xi|/rho <= {level:.4f}"
    print(f"\ntick: largest certified {d.tick_certified * 1e3:.4g} ms (this design's tick "
          f"certificate, beyond the paper: the sampled observer's box bound keeps "
          f"|xi| < rho{binding}); runs at {tick * 1e3:.4g} ms, substep "
          f"{d.scenario.substep * 1e3:.4g} ms{lowered}")
    if d.start_speed:
        robot, v0 = d.start_speed
        print(f"speed: the certificates assume {d.speed:.3g} m/s{speed_reason(d)}, a premise "
              f"that every run measures; "
              f"the loop's fastest robot at t = 0 is robot {robot} at {v0:.3g} m/s")
    failures = d.failures()
    print(f"\n{len(d.checks)} conditions checked: the paper's (eq. (14), Lemma 5, "
          "Assumptions 9 and 10, (i)-(iii), Theorem 2's rank), and this design's own, "
          "beyond the paper: the worst-case Step C check (a sufficient condition for the "
          "paper's Step C), the tick certificate (eqs. (12)-(13) for the sampled observer)"
          + (", the input authority" if d.scenario.u_max is not None else ""))
    for c in failures:
        print(f"FAILED {c.condition}{_own(c)} for {c.subject}: margin {c.margin:.4g} "
              f"({c.detail})")
    iii = next(c for c in d.checks if c.condition.startswith("(iii)"))
    print(f"(iii) margin {iii.margin:.4g} ({iii.detail})")
    for c in d.checks:
        if c.condition == designs.AUTHORITY and c.ok and not c.caveat:
            print(f"input authority (u_max = {d.scenario.u_max:g}; {OWN}) for {c.subject}: margin "
                  f"{c.margin:.4g}/s ({c.detail})")
    caveats = d.caveats()
    for c in caveats:
        print(f"caveat: {c.subject}: {c.caveat}")
    if failures:
        print(f"verdict: refused: {len(failures)} failed")
    elif caveats:
        print(f"verdict: not certified: {len(caveats)} condition(s) hold only on a caveat "
              "(above), every other condition holds; the swarm can run, but Theorem 2's "
              "guarantee is not shown for it")
    else:
        print("verdict: every condition holds: certified")


OWN = "this design's own condition, beyond the paper"


def _own(c) -> str:
    """The mark of a condition of this design's own that its name does not carry (the
    worst-case Step C's does)."""
    from ..core import design as designs
    own = c.condition == designs.AUTHORITY or c.condition.startswith("tick")
    return f" ({OWN})" if own else ""


def design_headline(d) -> str:
    """The first line of ``swarm sim`` and ``swarm up`` on a design that is not certified
    ("" on a certified one): what its run can and cannot show."""
    if d.status == "certified":
        return ""
    if d.status == "caveat":
        n = len(d.caveats())
        return (f"design: not certified ({n} caveat{'s' if n != 1 else ''}): the run below "
                "is an experiment, not a guarantee")
    n = len(d.failures())
    return (f"design: refused ({n} condition{'s' if n != 1 else ''} failed, below): "
            "running it anyway; the run below is an experiment, not a guarantee")


# --- runs ----------------------------------------------------------------------------

def print_verdict(v: Verdict) -> None:
    """The verdict of a run (``swarm sim``, ``swarm up``) as text."""
    c = v.counters
    # The design may have lowered the scenario's tick: the verdict says what ran.
    run = v.timing
    timing = (f"tick {run.tick * 1e3:g} ms, substep {run.substep * 1e3:g} ms, hold {run.hold}, "
              f"{run.integrator}" if v.mode != "continuous"
              else f"BDF, {c.get('nfev', 0)} rhs evaluations")
    print(f"{v.scenario}: {v.mode} ({timing}), {v.ticks} samples, wall {v.wall_time_s:.2f} s")
    _print_table(["task", "window", "least robustness", "held"],
                 [[f"phi_{t.agent}", f"[{t.window[0]:g},{t.window[1]:g}]",
                   "not reached" if t.least_robustness is None else f"{t.least_robustness:.4f}",
                   ("yes" if t.satisfied else "NO")
                   + ("  (added by the design: psi^Bound, Remark 9)" if t.added_by_design else "")
                   + ("  (goal narrowed by the design; it implies the task as written)"
                      if t.narrowed_from else "")] for t in v.tasks], "<<><")
    _print_table(["estimate", "used by", "max|x~|/delta", "max|xi|/rho", "held"],
                 [[f"x^{e.estimator}_{e.target}", "phi_" + ",".join(map(str, e.used_by)),
                   f"{e.max_error_over_delta:.4f}", f"{e.max_xi_over_rho:.4f}",
                   "yes" if e.held else "NO"] for e in v.estimates], "<<>><")
    lo, hi = v.task_e_range
    print(f"all {len(v.tasks)} tasks, all estimate pairs: max |x~|/delta "
          f"{v.all_pairs_max_error_over_delta:.4f}, max |xi|/rho "
          f"{v.all_pairs_max_xi_over_rho:.4f}; "
          f"task e in [{lo:.4f}, {hi:.4f}] (must be in (-1, 0))")
    if v.message:
        print("note:", v.message)
    top, assumed = v.max_speed, v.speed_assumed
    if v.certificate is None and top is not None and assumed is not None:  # an older verdict
        print(f"top robot speed {top:.2f} m/s from tick to tick (the tick certificate assumes "
              f"at most {assumed:g} m/s"
              f"{'' if top <= assumed else ': EXCEEDED, the certificate does not apply'})")
    if "input_peak" in c:
        share = c.get("input_saturated", 0) / max(c.get("input_samples", 0), 1)
        print(f"inputs: the saturated law, largest |u| {c['input_peak']:.4g}; at the bound "
              f"u_max in {share:.1%} of robot-ticks")
    bad = [k for k in ("observer_bound_violations", "estimate_bound_violations",
                       "funnel_violations", "onboard_funnel_violations") if c.get(k)]
    for k in bad:
        print(f"{k.replace('_', ' ')}: {c[k]}")
    # The run's outcome, the design's status and the certificate's premise, each apart.
    print("run: " + ("held: every task satisfied and every observer bound held" if v.ok
                     else "FAILED: a task or a bound did not hold, or the run stopped"))
    print("design: " + _DESIGN_WORDS.get(v.design_status or "", "not recorded (a verdict of "
                                          "an older version)"))
    if v.certificate is not None:
        print("certificate: " + v.certificate.describe())
    if not v.ok:
        print("verdict: FAILED")
    elif v.certified:
        print("verdict: held, on a certified design with every premise kept")
    else:
        print(f"verdict: held, but nothing certifies it: {_why_not_certified(v)}")


_DESIGN_WORDS = {"certified": "certified",
                 "caveat": "not certified (some conditions hold only on a caveat)",
                 "refused": "refused (a condition failed; run anyway)"}


def _why_not_certified(v: Verdict) -> str:
    why = []
    if v.design_status == "caveat":
        why.append("the design holds only on a caveat")
    elif v.design_status == "refused":
        why.append("the design is refused")
    if v.certificate is not None and not v.certificate.kept:
        why.append("the certificate is " + v.certificate.describe())
    return "; ".join(why) or "the design's conditions did not hold"


def print_run(v: Verdict, run: str) -> None:
    """The verdict of a distributed run (``swarm up``), and what its world counted."""
    print_verdict(v)
    c = v.counters
    print(f"distributed: run {run}, {c['messages_sent']} messages sent by the world, "
          f"{c['messages_received']} received, {c['deadline_misses']} deadline misses, "
          f"{c['rejected']} rejected; {c.get('run_seconds', 0):.2f} s of lockstep")
    if c.get("stalls"):
        longest = max(c["stalls"], key=lambda st: st["seconds"])
        print(f"stalls: {len(c['stalls'])} ticks waited over {c['stall_threshold_s']:g} s for "
              f"their inputs, "
              f"and every input came (the longest: tick {longest['tick']}, "
              f"{longest['seconds']:.1f} s, for agents {longest['awaited']})")


# --- bench ---------------------------------------------------------------------------

def bench_figures(s, K: int, ref_wall: float, v: Verdict | None, plain: dict,
                  secure: dict | None = None) -> dict:
    """The figures of ``swarm bench``: ``K`` ticks of the in-process reference in
    ``ref_wall`` seconds, and the distributed runs as ``cmd_bench`` measured them
    (``plain``, ``secure``), with ``v`` the plain run's verdict (None if it wrote none)."""
    c = v.counters if v is not None else {}
    ticks, run_s = plain["ticks"], plain["lockstep_s"]
    degree = sum(len(list(s.comm_graph().neighbors(i))) for i in s.agent_ids)
    agent_timing = v.distributed.agent_timing_s if v is not None and v.distributed else {}
    per_tick = lambda x: 1e3 * x / max(ticks, 1)  # noqa: E731
    figures = {
        "scenario": s.name, "tick_s": s.tick, "ticks": K, "agents": len(s.agents),
        "reference_ticks_per_s": K / ref_wall, "reference_wall_s": ref_wall,
        "distributed_ok": plain["ok"], "distributed_ticks": ticks,
        "distributed_ticks_per_s": plain["ticks_per_s"],
        "distributed_lockstep_s": run_s, "distributed_wall_s": plain["wall_s"],
        "distributed_startup_s": plain["startup_s"],
        "messages_per_tick": {"observations": len(s.agents), "neighbour_deliveries": degree,
                              "inputs": len(s.agents)},
        "world_ms_per_tick": {k: per_tick(x) for k, x in c.get("timing_s", {}).items()},
        "agent_ms_per_tick_mean": {
            phase: float(np.mean([per_tick(t[phase]) for t in agent_timing.values()]))
            for phase in ("wait_world", "wait_neighbours", "compute")} if agent_timing else {},
        "real_time_factor": (K * s.tick) / run_s if ticks else 0.0,
        "cpu_ms_per_tick": _cpu_per_tick(c, agent_timing, ticks),
        "memory": plain["memory"],
    }
    if secure is not None:
        figures["secure"] = {k: secure[k] for k in ("ok", "ticks_per_s", "lockstep_s", "wall_s")}
        figures["secure_to_plain_ticks_per_s"] = (secure["ticks_per_s"]
                                                  / max(plain["ticks_per_s"], 1e-9))
    return figures


def print_bench(f: dict) -> None:
    """``swarm bench`` as text, from ``bench_figures``."""
    print(f"{f['scenario']}: {f['agents']} agents, {f['ticks']} ticks of {f['tick_s'] * 1e3:g} ms")
    print(f"in-process reference: {f['reference_ticks_per_s']:.0f} ticks/s "
          f"({f['reference_wall_s']:.2f} s)")
    print(f"distributed: {f['distributed_ticks_per_s']:.0f} ticks/s "
          f"({f['distributed_lockstep_s']:.2f} s of lockstep, {f['distributed_wall_s']:.2f} s "
          f"with start-up), verdict {'held' if f['distributed_ok'] else 'FAILED'}")
    if f["distributed_startup_s"] is not None:
        print(f"start-up: {f['distributed_startup_s']:.1f} s from the launch to tick 0 "
              f"(one design, {f['agents'] + 1} processes)")
    m = f["messages_per_tick"]
    print(f"messages per tick: {m['observations']} observations, "
          f"{m['neighbour_deliveries']} neighbour deliveries, {m['inputs']} inputs")
    w = f["world_ms_per_tick"]
    print("world, ms per tick: " + ", ".join(f"{k} {x:.2f}" for k, x in w.items()))
    a = f["agent_ms_per_tick_mean"]
    print("agent (mean), ms per tick: " + ", ".join(f"{k} {x:.2f}" for k, x in a.items()))
    cpu = f["cpu_ms_per_tick"]
    if cpu:
        print(f"CPU, ms per tick: world {cpu['world']:.2f} (of it Zenoh's threads "
              f"{cpu['world_zenoh_threads']:.2f}), agents in all {cpu['agents']:.2f} (Zenoh's "
              f"threads {cpu['agents_zenoh_threads']:.2f}); Zenoh's threads take "
              f"{100 * cpu['zenoh_share']:.0f}% of the run's CPU")
        print(f"CPU, ms per tick, by what it does: laws {cpu['laws']:.2f} (the agents' "
              f"observers and controllers), physics {cpu['physics']:.2f} (the world's "
              f"integration), bus {cpu['bus_python'] + cpu['zenoh_threads']:.2f} (Python's "
              f"side: waking, decoding, encoding, putting {cpu['bus_python']:.2f}; Zenoh's "
              f"threads {cpu['zenoh_threads']:.2f})")
    print(f"real-time factor: {f['real_time_factor']:.2f} (simulated s per wall s)")
    mem = f["memory"]
    if mem.get("peak_rss_mb"):
        peaks = mem["peak_rss_mb"]
        agents = [x for n, x in peaks.items() if n.startswith("agent")]
        print(f"memory: {mem['pss_total_mb']:.0f} MB in all (proportional set of every "
              f"process); peak resident set: world {peaks.get('world', 0):.0f} MB, an agent "
              f"at most {max(agents, default=0):.0f} MB (shared pages counted in each)")
    if "secure" in f:
        sec = f["secure"]
        print(f"secure (TLS, access control): {sec['ticks_per_s']:.0f} ticks/s "
              f"({sec['lockstep_s']:.2f} s of lockstep, {sec['wall_s']:.2f} s with start-up), "
              f"verdict {'held' if sec['ok'] else 'FAILED'}; "
              f"{f['secure_to_plain_ticks_per_s']:.2f} x the plain run's ticks/s")


def print_bench_curve(rows: list[dict]) -> None:
    """``swarm bench --agents N,N,...`` as text: one row per N, from ``bench_figures``
    (with ``design_s``, ``horizon_s`` and ``left_behind``, as ``cmd_bench`` adds them).

    CPU per agent per tick is the run's CPU per tick split as ``print_bench`` splits it
    (laws, physics, the bus's Python side, Zenoh's threads), divided by N."""
    def us_per_agent(f: dict, key: str) -> str:
        cpu = f["cpu_ms_per_tick"]
        return f"{1e3 * cpu[key] / f['agents']:.0f}" if cpu else "-"

    body = []
    for f in rows:
        mem = f["memory"]
        peaks = mem.get("peak_rss_mb", {})
        agents = [x for n, x in peaks.items() if n.startswith("agent")]
        body.append([
            str(f["agents"]), f"{f['ticks']} x {f['tick_s'] * 1e3:.3g}",
            f"{f['design_s']:.1f}",
            "-" if f["distributed_startup_s"] is None else f"{f['distributed_startup_s']:.1f}",
            f"{f['reference_ticks_per_s']:.0f}", f"{f['distributed_ticks_per_s']:.1f}",
            f"{f['real_time_factor']:.3f}",
            us_per_agent(f, "laws"), us_per_agent(f, "physics"),
            us_per_agent(f, "bus_python"), us_per_agent(f, "zenoh_threads"),
            f"{mem['pss_total_mb']:.0f}" if mem else "-",
            f"{max(agents, default=0):.0f} / {peaks.get('world', 0):.0f}" if peaks else "-",
            "held" if f["distributed_ok"] else "held to horizon" if f["held_to_horizon"]
            else "FAILED",
            str(len(f["left_behind"]))])
    _print_table(["N", "ticks x ms", "design s", "start-up s", "ref ticks/s", "ticks/s",
                  "real time", "laws", "physics", "bus py", "zenoh", "PSS MB",
                  "peak RSS agent/world MB", "verdict", "left"], body, ">>>>>>>>>>>>><>")
    short = [f for f in rows if f.get("short_horizon")]
    print("CPU columns: microseconds per agent per tick (laws: the agents' observers and "
          "controllers; physics: the world's integration; bus: Python's side, then Zenoh's "
          "threads). start-up: launch to tick 0. left: processes still there after the run. "
          "held to horizon: every bound and funnel held, and every task window reached "
          "(none, on a horizon before the windows) satisfied.")
    if short:
        print("a short horizon for " + ", ".join(f"N = {f['agents']} ({f['horizon_s']:.3g} s)"
                                                 for f in short)
              + " (reference and distributed run alike), so that the large swarms finish "
              "in minutes; --horizon sets one for all")


def _cpu_per_tick(world: dict, agent_timing: dict, ticks: int) -> dict:
    """CPU milliseconds per tick of the lockstep loop: the world's and all agents', each
    split into the main thread and the rest (Zenoh's threads and the subscription
    callbacks they run); of the main threads, the laws' (the agents' AgentLaws.publish
    and .update) and the physics' (the world's step), and what is left: the bus's Python
    side (waking, decoding, encoding, putting) and the loops around it."""
    if not ticks or "cpu_process_s" not in world or not agent_timing:
        return {}
    per = 1e3 / ticks
    w, w_main = world["cpu_process_s"], world["cpu_main_thread_s"]
    a = sum(t.get("cpu_process", 0.0) for t in agent_timing.values())
    a_main = sum(t.get("cpu_main_thread", 0.0) for t in agent_timing.values())
    laws = sum(t.get("cpu_laws", 0.0) for t in agent_timing.values())
    physics = world.get("cpu_physics_s", 0.0)
    return {"world": w * per, "world_zenoh_threads": (w - w_main) * per,
            "agents": a * per, "agents_zenoh_threads": (a - a_main) * per,
            "zenoh_share": ((w - w_main) + (a - a_main)) / max(w + a, 1e-12),
            "laws": laws * per, "physics": physics * per,
            "bus_python": (w_main + a_main - laws - physics) * per,
            "zenoh_threads": ((w - w_main) + (a - a_main)) * per}


# --- analyze -------------------------------------------------------------------------

def print_analysis(report: Analysis, out: str | None) -> None:
    """``swarm analyze`` as text; ``out``: where report.md and the figures were written."""
    print(f"{report.scenario} (run {report.run}): {report.ticks_recorded} ticks, "
          f"up to t = {report.ends_at_s:.3f} s"
          + ("" if report.complete else f"; TRUNCATED: {report.end_note}"))
    _print_table(["task", "least robustness", "satisfied"],
                 [[f"phi_{t.agent}", "window not recorded" if not t.window_recorded
                   else f"{t.least_robustness:.4f}", "yes" if t.satisfied else "NO"]
                  for t in report.tasks], "<><")
    read = [e for e in report.estimates if e.used_by]
    if read:
        _print_table(["estimate", "max|x~|/delta", "max|xi|/rho", "first broken"],
                     [[f"x^{e.estimator}_{e.target}", f"{e.max_error_over_delta:.4f}",
                       f"{e.max_xi_over_rho:.4f}",
                       "-" if e.first_break_s is None else f"{e.first_break_s:g} s"]
                      for e in read], "<>><")
    worst = max((e.max_error_over_delta for e in report.estimates), default=None)
    largest = "none to check" if worst is None else f"max |x~|/delta {worst:.4f}"
    print(f"all {len(report.estimates)} estimates: {largest}; "
          f"{sum(l.gaps for l in report.links)} gaps and "
          f"{sum(l.held_ticks for l in report.links)} held messages over "
          f"{len(report.links)} links")
    for f in report.faults:
        broken = f.broken_bounds
        print(f"fault: {f.fault}: {len(broken)} bounds broken"
              + (f" (largest |x~|/delta {max(b.max_error_over_delta for b in broken):.3f}), "
                 + ("all recovered" if f.recovered else "NOT all recovered") if broken else "")
              + (f"; tasks broken {list(f.tasks_broken)}" if f.tasks_broken else "; tasks held"))
    if report.stop_reason and report.stop_reason != "horizon":
        print(f"stopped: {report.stop_reason}")
    if out:
        print(f"report: {Path(out) / 'report.md'} and {Path(out) / 'report.html'} "
              f"with {len(report.figures)} figures")
    print("verdict:", "every task satisfied and every bound held" if report.ok else "FAILED")


# --- progress ------------------------------------------------------------------------

class ReadingProgress:
    """The bar of ``swarm analyze`` and ``swarm replay`` while they read a recording, on
    stderr: bytes read, rate and ETA, as ``swarm COMMAND: reading``.

    tqdm draws it only when stderr is a terminal; into a pipe or a log file it writes
    nothing (no ``\\r``). Called with the fraction read, as ``read_recording`` reports it;
    a clean exit from the ``with`` block fills it to 100%, since the reader reports only
    every few thousand records. ``shown=False`` (``--json``): no bar, terminal or not.
    """

    def __init__(self, command: str, path: str | Path, shown: bool = True):
        self.command, self.path, self.shown = command, Path(path), shown
        self.bar = None

    def __enter__(self) -> ReadingProgress:
        from tqdm import tqdm
        # No monitor thread (tqdm's, which outlives the bar): a process with a second
        # thread may not fork a run's processes (runtime/forking.py), and we update often.
        tqdm.monitor_interval = 0
        try:
            total = self.path.stat().st_size
        except OSError:  # the reader names a missing file, with its own words
            total = 0
        self.bar = tqdm(total=total, desc=f"swarm {self.command}: reading", unit="B",
                        unit_scale=True, unit_divisor=1024, leave=True,
                        disable=None if self.shown else True,
                        dynamic_ncols=True)
        return self

    def __call__(self, fraction: float) -> None:
        if self.bar is not None and self.bar.total:
            self.bar.update(max(0, int(fraction * self.bar.total) - self.bar.n))
        if fraction >= 1.0:  # read: the bar ends, before what the command does next
            self.__exit__(None, None, None)

    def __exit__(self, kind, value, traceback) -> None:
        if self.bar is None:
            return
        if kind is None and self.bar.total:
            self.bar.update(self.bar.total - self.bar.n)
        self.bar.close()
        self.bar = None
