"""``swarm falsify FILE``: the search of ``core/falsify.py``, its report and its worst case."""

from __future__ import annotations

import sys
from pathlib import Path

from ..core import jsonio
from ..core.errors import EXIT_FAILED, EXIT_OK, SwarmError

__all__ = ["cmd_falsify"]


def cmd_falsify(args) -> int:
    from ..core import falsify, sim
    from ..core.scenarios import scenario, scenario_toml
    from ..runtime import design_file
    s = scenario.load(args.scenario)
    if args.out and Path(args.out).exists() and not args.force:
        raise SwarmError(f"--out {args.out}: the file exists (--force overwrites it)")
    # The file as swarm sim runs it: the reference the search is measured against.
    d_file = design_file.design_for(s, None)
    baseline = falsify.margins(sim.run_lockstep(d_file), d_file)

    def progress(trial) -> None:
        if not args.json and not args.quiet:
            m = trial.margins
            print(f"  {trial.initial}: {trial.disturbance.kind:21} score {m.score:+.5f}"
                  + ("  VIOLATION" if m.violated else ""), file=sys.stderr)

    search = falsify.falsify(s, lambda c: design_file.design_for(c, None), args.budget,
                             seed=args.seed, progress=progress)
    worst = search.worst
    if args.out:
        text = scenario_toml.dumps(falsify.worst_scenario(search))
        if scenario.loads(text) != falsify.worst_scenario(search):
            raise AssertionError("the worst case does not read back as written")  # a bug
        Path(args.out).write_text(text, encoding="utf-8")
    found = bool(search.violations)
    if args.json:
        print(jsonio.dumps({
            "scenario": s.name, "budget": args.budget, "seed": args.seed,
            "wall_time_s": search.wall_time, "violation": found,
            "as_file": {"design_certified": d_file.certified, "design_ok": d_file.ok,
                        "margins": baseline.to_json()},
            "designs": {name: {"certified": d.certified, "ok": d.ok,
                               "runs": sum(t.initial == name for t in search.trials)}
                        for name, d in search.designs.items()},
            "worst": {"initial": worst.initial, "disturbance": worst.disturbance.kind,
                      "margins": worst.margins.to_json()},
            "violations": len(search.violations), "out": args.out}))
    else:
        _print(s, args, d_file, baseline, search)
    return EXIT_FAILED if found else EXIT_OK


def _standing(d) -> str:
    return "certified" if d.certified else "not certified (on a caveat)" if d.ok \
        else "refused"


def _print(s, args, d_file, baseline, search) -> None:
    worst = search.worst
    print(f"swarm falsify: {s.name}: {len(search.trials)} runs in {search.wall_time:.1f} s "
          f"(search seed {args.seed})")
    print(f"as the file says ({s.disturbance.kind} disturbance; design "
          f"{_standing(d_file)}):")
    _print_margins(baseline)
    for name, d in search.designs.items():
        runs = sum(t.initial == name for t in search.trials)
        print(f"initial errors {name}: design {_standing(d)}, {runs} runs")
    print(f"worst found (initial errors {worst.initial}, disturbance "
          f"{worst.disturbance.kind}):")
    _print_margins(worst.margins)
    if args.out:
        print(f"wrote {args.out}: swarm sim {args.out} runs it again")
    if search.violations:
        first = search.violations[0]
        print(f"VIOLATION: {len(search.violations)} of {len(search.trials)} runs did not hold "
              f"(first: initial errors {first.initial}, disturbance {first.disturbance.kind}"
              + (f": {first.margins.message}" if first.margins.message else "") + ")")
    else:
        print("no violation found")


def _print_margins(m) -> None:
    if m.status:
        print(f"  the run stopped: {m.message}")
    print(f"  task e:      {m.task_e:.6g} from the funnel's edge ({m.task_e_at})")
    print(f"  robustness:  {m.robustness:.6g} least in a window, {m.robustness_share:.4g} of "
          f"rho_max ({m.robustness_at})")
    print(f"  |xi|/rho:    {m.xi_over_rho:.6g} ({m.xi_at})")
    print(f"  |x~|/delta:  {m.error_over_delta:.6g} ({m.error_at})")
