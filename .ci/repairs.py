"""The way forward, measured on the 200-scenario sweep (tests/core/test_soundness.py's SWEEP).

    python .ci/repairs.py OUT.jsonl [--max-agents N] [--part I/K] [--runs] [--no-repair]
    python .ci/repairs.py --summary OUT.jsonl

Per scenario, one JSON line: the design's outcome as written, with its free parameters
chosen (design.choose), and, where that is not certified, the repair's (design.repair):
its changes, their relative sizes, its time; each repaired scenario run in lockstep and in
continuous time. ``--runs`` runs the designs as written and as chosen too (held or not,
whatever their outcome); ``--no-repair`` stops after the choice. A line already in
OUT.jsonl is not measured again, so a stopped measurement goes on where it stopped;
``--part I/K`` takes every K-th scenario from the I-th, for K processes at once.
``--summary`` prints the counts and the distributions.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(ROOT / "tests" / "core")]


def _held(d) -> dict:
    from swarm_runtime.core import sim
    out = {}
    for mode, run in (("lockstep", sim.run_lockstep), ("continuous", sim.run_continuous)):
        try:
            out[mode] = bool(sim.verdict(run(d), d).ok)
        except Exception as exc:  # a run that raises is not held; say why
            out[mode] = f"error: {exc!r}"
    return out


def measure(kind: str, n: int, seed: int, runs: bool, repair_it: bool = True) -> dict:
    from swarm_runtime.core import design as designs
    from swarm_runtime.core.design import repair
    from swarm_runtime.core.scenarios import generate, scenario, scenario_toml
    s = scenario.loads(generate.random_scenario(n, seed=seed, tasks=kind))
    started = time.perf_counter()
    d = designs.design(s)
    rec: dict = {"kind": kind, "n": n, "seed": seed, "as_written": d.status,
                 "design_s": time.perf_counter() - started}
    if runs:
        rec["as_written_held"] = _held(d)
    if d.certified:
        return rec
    started = time.perf_counter()
    chosen = designs.design(s, choose=True)
    rec.update(chosen=chosen.status, chosen_params=chosen.chosen, tried=chosen.chosen_tried,
               choose_s=time.perf_counter() - started)
    if runs and chosen.chosen:
        rec["chosen_held"] = _held(chosen)
    if not repair_it:
        return rec
    r = repair.repair(s, chosen)
    rec.update(repaired=r.design.status, repair_s=r.seconds, designs=r.designs,
               edits=[{"task": e.change.agent, "kind": e.change.kind, "relative": e.relative,
                       "before": e.before, "after": e.after} for e in r.edits],
               binding=sorted({f"{c.condition} for {c.subject}"
                               for c in r.design.failures() + r.design.caveats()}))
    if r.certified:
        written = scenario.loads(scenario_toml.dumps(r.scenario))
        rec["repaired_held"] = _held(designs.design(written))
    return rec


def summary(path: Path) -> None:
    import numpy as np
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    print(f"{len(rows)} scenarios")

    def count(key):
        out: dict = {}
        for r in rows:
            out[r.get(key, r["as_written"])] = out.get(r.get(key, r["as_written"]), 0) + 1
        return out
    print("as written:", count("as_written"))
    print("free parameters chosen:", count("chosen"))
    for key in ("as_written_held", "chosen_held"):
        held = [r for r in rows if key in r]
        for status in ("certified", "caveat", "refused"):
            of = [r for r in held if r[key.replace("_held", "") if key != "chosen_held"
                                      else "chosen"] == status]
            if of:
                both = sum(r[key].get("lockstep") is True and r[key].get("continuous") is True
                           for r in of)
                print(f"  {key} {status}: {both} of {len(of)} held in both modes")
    need = [r for r in rows if r["as_written"] != "certified"]
    fixed = [r for r in need if r.get("repaired") == "certified"]
    print(f"not certified as written: {len(need)}; certified by the choice alone: "
          f"{sum(r.get('chosen') == 'certified' for r in need)}; certified repairs: "
          f"{len(fixed)} ({len(fixed) / max(len(need), 1):.0%})")
    held = [r for r in fixed if r.get("repaired_held", {}).get("lockstep") is True
            and r["repaired_held"].get("continuous") is True]
    print(f"certified repairs that held in lockstep and continuous: {len(held)} of {len(fixed)}")
    for r in fixed:
        if r not in held:
            print(f"  NOT HELD: {r['kind']} {r['n']} {r['seed']}: {r.get('repaired_held')}")
    from swarm_runtime.core.design.repair import PARAMETERS
    rel = [e["relative"] for r in fixed for e in r["edits"]
           if not math.isnan(e["relative"]) and e["kind"] not in PARAMETERS]
    par = [e["relative"] for r in fixed for e in r["edits"] if e["kind"] in PARAMETERS]
    added = sum(e["kind"] == "goal region added" for r in fixed for e in r["edits"])
    kinds: dict = {}
    for r in fixed:
        for e in r["edits"]:
            kinds[e["kind"]] = kinds.get(e["kind"], 0) + 1
    print("edits of the certified repairs, by kind:", kinds)
    if rel:
        print(f"relative changes of the certified repairs' {len(rel)} sized task edits: median "
              f"{np.median(rel):.1%}, 90th percentile {np.percentile(rel, 90):.1%}, largest "
              f"{max(rel):.1%}; {added} goal regions added")
    if par:
        print(f"and {len(par)} parameter edits (rho_max lowered, u_max): median "
              f"{np.median(par):.1%}, largest {max(par):.1%}")
    untouched = sum(not any(e["kind"] not in PARAMETERS for e in r["edits"]) for r in fixed)
    print(f"certified repairs that leave every task as written: {untouched} of {len(fixed)}")
    per = [len(r["edits"]) for r in fixed]
    if per:
        print(f"edits per certified repair: median {np.median(per):g}, largest {max(per)}")
    secs = [r["repair_s"] + r.get("choose_s", 0.0) for r in need if "repair_s" in r]
    if secs:
        print(f"time of a repair (the choice and the search): median {np.median(secs):.0f} s, "
              f"90th percentile {np.percentile(secs, 90):.0f} s, largest {max(secs):.0f} s")
    left: dict = {}
    for r in need:
        if r.get("repaired") != "certified":
            for b in r.get("binding", []):
                cond = b.split(" for ")[0]
                left[cond] = left.get(cond, 0) + 1
    print("still binding where no repair certified:", left)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--summary", action="store_true")
    p.add_argument("--max-agents", type=int, default=64)
    p.add_argument("--part", default="0/1")
    p.add_argument("--runs", action="store_true")
    p.add_argument("--no-repair", action="store_true")
    a = p.parse_args()
    out = Path(a.out)
    if a.summary:
        summary(out)
        return 0
    from test_soundness import SWEEP
    part, parts = map(int, a.part.split("/"))
    lines = out.read_text().splitlines() if out.exists() else []
    done = {(r["kind"], r["n"], r["seed"]) for r in map(json.loads, filter(str.strip, lines))}
    for index, (kind, n, seed) in enumerate(SWEEP):
        if index % parts != part or n > a.max_agents or (kind, n, seed) in done:
            continue
        rec = measure(kind, n, seed, a.runs, not a.no_repair)
        with out.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        print(kind, n, seed, rec["as_written"], rec.get("chosen", ""), rec.get("repaired", ""),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
