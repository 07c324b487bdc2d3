"""``swarm bench``: one scenario's reference and distributed runs, or a curve of generated
grids (``--agents N,N,...``), as the figures docs/bench.md keeps."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..core import jsonio
from ..core.errors import EXIT_FAILED, EXIT_OK, SwarmError
from ..core.verdict import RunStatus, Verdict
from ..runtime.flags import timing_overrides
from .report import bench_figures, print_bench
from .up import check_scheduling_variable


def cmd_bench(args) -> int:
    import tempfile

    from .parser import bench_agent_counts
    if (args.scenario is None) == (args.agents is None):
        raise SwarmError("give a scenario file or --agents N (a generated grid swarm), "
                         "not both and not neither")
    check_scheduling_variable()
    counts = bench_agent_counts(args.agents) if args.agents is not None else ()
    if len(counts) > 1 or (args.agents is not None and "," in args.agents):
        return _bench_curve(args, counts)
    generated = None
    if counts:
        from ..core.scenarios import generate
        generated = tempfile.TemporaryDirectory()
        args.scenario = str(Path(generated.name) / f"grid{counts[0]}.toml")
        Path(args.scenario).write_text(generate.grid_scenario(counts[0]), encoding="utf-8")
    try:
        figures = _bench_one(args, args.scenario, timing_overrides(args))
    finally:
        if generated is not None:
            generated.cleanup()
    if args.json:
        print(jsonio.dumps(figures))
    else:
        print_bench(figures)
    ok = figures["distributed_ok"] and (args.secure is None or figures["secure"]["ok"])
    return EXIT_OK if ok else EXIT_FAILED


# swarm bench --agents N,N,...: above this many robots a run takes a short horizon
# unless --horizon is given, so that 256 robots finish in minutes, not an hour.
CURVE_FULL_HORIZON_UP_TO = 64


def curve_short_horizon(agents: int) -> float:
    """The horizon [s] of a curve's run of ``agents`` robots, above
    ``CURVE_FULL_HORIZON_UP_TO``: 1 s at 128, falling as 1 / N^2 (the design's tick falls
    3.1 times from 64 robots to 128, and each tick costs about N), to two significant
    digits.

    >>> curve_short_horizon(128), curve_short_horizon(256)
    (1.0, 0.25)
    """
    return float(f"{(128 / agents) ** 2:.2g}")


def _bench_one(args, path: str, overrides: dict) -> dict:
    """``swarm bench`` of one scenario file: the reference, the distributed run (and the
    secure one with --secure), as ``report.bench_figures``; with the seconds its design
    took in this process (``design_s``: 0 or so when the design cache had it)."""
    import tempfile

    from ..runtime import design_file, launcher
    from ..core import kernels, sim
    from ..core.scenarios import scenario
    s = scenario.load(path, **overrides)
    t_design = time.perf_counter()
    d = design_file.design_for(s, None)
    design_s = time.perf_counter() - t_design
    # Compiled kernels loaded first: the distributed run's processes load theirs before
    # tick 0 too (kernels.warm), and 0.1-0.3 s each is start-up, not ticks.
    kernels.warm()
    t0 = time.perf_counter()
    ref = sim.run_lockstep(d)
    ref_wall = time.perf_counter() - t0
    K = len(ref.times) - 1

    def distributed(secure) -> tuple[Verdict | None, dict]:
        """One run as processes: its verdict, and ok, ticks/s, lockstep, wall and start-up
        seconds (start-up: from the launch, design included, to tick 0)."""
        with tempfile.TemporaryDirectory() as tmp:
            launch = launcher.up(path, s.agent_ids, out=tmp, progress=False,
                                 overrides=overrides, record=False, secure=secure,
                                 started_unix=time.time(), sample_memory=True)
        v = launch.verdict
        c = v.counters if v is not None else {}
        run_s, ticks = c.get("run_seconds", float("nan")), c.get("ticks", 0)
        memory = launch.memory
        return v, {"ok": v is not None and v.ok, "ticks": ticks,
                   "ticks_per_s": ticks / run_s if ticks else 0.0, "lockstep_s": run_s,
                   "wall_s": launch.wall_time, "startup_s": launch.startup_s,
                   "memory": {"pss_total_mb": memory.pss_mb,
                              "peak_rss_mb": dict(memory.peak_mb)} if memory else {}}

    v, plain = distributed(None)
    # The secure run in the same invocation, so that the ratio means something.
    secure = distributed(args.secure)[1] if args.secure is not None else None
    figures = bench_figures(d.scenario, K, ref_wall, v, plain, secure)  # the tick it ran
    figures["design_s"] = design_s
    figures["held_to_horizon"] = _held_to_horizon(v)
    return figures


def _held_to_horizon(v: Verdict | None) -> bool:
    """The distributed run reached its horizon with no missed deadline, and held there:
    every estimate within its bound, every funnel's e in (-1, 0), every task whose window
    it reached satisfied. A horizon cut short of the task windows (the curve's large
    swarms) leaves them unreached, which the verdict counts as not satisfied."""
    if v is None or v.status != RunStatus.HORIZON or v.stop_reason != "horizon":
        return False
    lo, hi = v.task_e_range
    return (v.counters.get("deadline_misses", 0) == 0 and -1.0 < lo and hi < 0.0
            and v.all_pairs_max_xi_over_rho < 1.0 and all(e.held for e in v.estimates)
            and all(t.satisfied or not t.evaluated for t in v.tasks))


def _bench_curve(args, counts: tuple[int, ...]) -> int:
    """``swarm bench --agents 16,64,...``: one generated grid per N, benched in turn; one
    table row per N (with --json, a list of the one-N figures, each with the horizon it
    ran and the processes it left behind).

    Each N is benched by a ``swarm bench --agents N --json`` of its own: a process that
    has run a swarm no longer forks the next one's processes (``forking.safe``), and
    each would start by exec, slower and larger than the one-N bench measures."""
    import json
    import subprocess

    from .report import print_bench_curve
    rows = []
    for n in counts:
        overrides = timing_overrides(args)
        short = n > CURVE_FULL_HORIZON_UP_TO and "horizon" not in overrides
        if short:
            overrides["horizon"] = curve_short_horizon(n)
        argv = [sys.executable, "-m", "swarm_runtime.cli", "bench", "--agents", str(n),
                "--json", *(x for k, v in overrides.items() for x in (f"--{k}", str(v)))]
        if args.secure is not None:
            argv += ["--secure", args.secure] if args.secure else ["--secure"]
        print(f"swarm bench: {n} robots"
              + (f", horizon {overrides['horizon']:g} s (short, above "
                 f"{CURVE_FULL_HORIZON_UP_TO} robots; --horizon sets it)" if short else "")
              + " ...", file=sys.stderr, flush=True)
        done = subprocess.run(argv, stdout=subprocess.PIPE, text=True)
        try:
            figures = json.loads(done.stdout)
        except ValueError:
            raise SwarmError(f"the bench of {n} robots gave no figures (exit status "
                             f"{done.returncode}); its errors are above") from None
        figures["horizon_s"] = figures["ticks"] * figures["tick_s"]
        figures["short_horizon"] = short
        figures["left_behind"] = _processes_running(argv)
        rows.append(figures)
    if args.json:
        print(jsonio.dumps(rows))
    else:
        print_bench_curve(rows)
    ok = all(f["held_to_horizon"] and not f["left_behind"]
             and (args.secure is None or f["secure"]["ok"]) for f in rows)
    return EXIT_OK if ok else EXIT_FAILED


def _processes_running(argv: list[str]) -> list[int]:
    """The ids of the processes whose command line is ``argv``: a bench's own process and
    its forked children carry it (none once it has exited and stopped every process)."""
    want, found = "\0".join(argv) + "\0", []
    for entry in Path("/proc").iterdir() if Path("/proc").is_dir() else ():
        if not entry.name.isdigit():
            continue
        try:
            if (entry / "cmdline").read_text(errors="replace") == want:
                found.append(int(entry.name))
        except OSError:
            continue  # it ended meanwhile
    return sorted(found)


