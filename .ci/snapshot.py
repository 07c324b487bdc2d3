"""``python .ci/snapshot.py OUT.pkl`` and ``python .ci/snapshot.py --compare A.pkl B.pkl``:
whether a change left the runs as they were, to the bit.

The first form designs and runs, in this process and from this checkout, the case study
(lockstep and continuous), its faulted and lossy variants and the 64-robot grid, and keeps
every number of each design, run result and verdict, flattened to {path: value} (floats by
their hex, arrays by their bytes, dtype and shape). Wall times are left out. Set
SWARM_DESIGNS to an empty directory of its own, so that the designs are made, not read
from a cache. The second form compares two snapshots, as made before and after a change,
and exits 0 only when they are equal. An IntEnum and an int of one value are one value.
"""

from __future__ import annotations

import dataclasses
import enum
import os
import pickle
import sys
import time

RUNS = {"paper16-lockstep": ("scenarios/paper16.toml", "lockstep"),
        "paper16-continuous": ("scenarios/paper16.toml", "continuous"),
        "faults": ("scenarios/paper16-faults.toml", "lockstep"),
        "loss": ("scenarios/paper16-loss.toml", "lockstep"),
        "grid64": ("scenarios/grid64.toml", "lockstep")}
TIMES = ("wall_time", "seconds", "elapsed")  # keys holding a duration: not compared


def flatten(obj, path: str, out: dict, seen: set, depth: int = 0) -> None:
    """Every leaf of ``obj`` under ``path``: numbers, strings, arrays, enums."""
    import numpy as np
    if depth > 12:
        return
    if isinstance(obj, np.ndarray):
        data = repr(obj.tolist()) if obj.dtype == object else obj.tobytes()
        out[path] = ("array", obj.dtype.str, obj.shape, data)
    elif isinstance(obj, np.generic):
        out[path] = ("scalar", obj.dtype.str, obj.tobytes())
    elif isinstance(obj, enum.IntEnum):
        out[path] = ("value", "int", int(obj))
    elif isinstance(obj, enum.Enum):
        out[path] = ("enum", type(obj).__name__, obj.value)
    elif isinstance(obj, float):
        out[path] = ("value", "float", obj.hex())
    elif isinstance(obj, (int, str, bool, bytes, type(None))):
        out[path] = ("value", type(obj).__name__, obj)
    elif isinstance(obj, os.PathLike):
        out[path] = ("path", os.fspath(obj))
    elif isinstance(obj, dict):
        for k, v in obj.items():
            flatten(v, f"{path}[{k!r}]", out, seen, depth + 1)
    elif isinstance(obj, (list, tuple, set, frozenset)):
        items = sorted(obj, key=repr) if isinstance(obj, (set, frozenset)) else list(obj)
        out[path + "#len"] = ("len", len(items))
        for i, v in enumerate(items):
            flatten(v, f"{path}[{i}]", out, seen, depth + 1)
    elif isinstance(obj, type) or callable(obj) and not hasattr(obj, "__dict__"):
        return
    elif id(obj) not in seen:
        seen.add(id(obj))
        if dataclasses.is_dataclass(obj):
            fields = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
        elif hasattr(obj, "__dict__"):
            fields = {k: v for k, v in vars(obj).items()
                      if not callable(v) or hasattr(v, "__dict__")}
        else:
            out[path] = ("repr", repr(obj))
            return
        for k, v in fields.items():
            flatten(v, f"{path}.{k}", out, seen, depth + 1)


def snapshot(out_path: str, runs: list[str]) -> None:
    sys.path.insert(0, os.getcwd())  # this checkout's package, before an installed one
    from swarm_runtime.core import sim
    try:
        from swarm_runtime.core.scenarios import scenario
    except ImportError:  # a checkout from before core/scenarios/
        from swarm_runtime.core import scenario  # type: ignore[attr-defined,no-redef]
    from swarm_runtime.runtime import design_file
    snap: dict = {}
    for name in runs:
        file, mode = RUNS[name]
        began = time.perf_counter()
        d = design_file.design_for(scenario.load(file), None)
        designed = time.perf_counter()
        r = sim.run_continuous(d) if mode == "continuous" else sim.run_lockstep(d)
        ran = time.perf_counter()
        v = sim.verdict(r, d)
        for part, obj in (("design", d), ("result", r), ("verdict", v.to_json())):
            flatten(obj, f"{name}.{part}", snap, set())
        print(f"{name}: design {designed - began:.1f} s, run {ran - designed:.1f} s, exit "
              f"status {v.exit_status}, {len(snap)} values so far", flush=True)
    with open(out_path, "wb") as f:
        pickle.dump(snap, f)


def compare(before_path: str, after_path: str) -> bool:
    with open(before_path, "rb") as f:
        before = pickle.load(f)
    with open(after_path, "rb") as f:
        after = pickle.load(f)
    timed = [k for k in {*before, *after} if any(t in k for t in TIMES)]
    for k in timed:
        before.pop(k, None)
        after.pop(k, None)
    only_before = sorted(before.keys() - after.keys())
    only_after = sorted(after.keys() - before.keys())
    differing = [k for k in sorted(before.keys() & after.keys()) if before[k] != after[k]]
    print(f"{len(before)} values before, {len(after)} after: {len(only_before)} only before, "
          f"{len(only_after)} only after, {len(differing)} differing")
    for label, keys in (("only before", only_before), ("only after", only_after),
                        ("differs", differing)):
        for k in keys[:20]:
            print(f"  {label}: {k}")
    equal = not (only_before or only_after or differing)
    print("BIT-EQUAL" if equal else "NOT EQUAL")
    return equal


def main(argv: list[str]) -> int:
    if len(argv) == 3 and argv[0] == "--compare":
        try:
            return 0 if compare(argv[1], argv[2]) else 1
        except (OSError, pickle.UnpicklingError, EOFError) as exc:
            print(f"snapshot: cannot read a snapshot: {exc}", file=sys.stderr)
            return 2
    if not argv or argv[0].startswith("-") or any(a not in RUNS for a in argv[1:]):
        print(__doc__.strip().split("\n\n")[0] + f"\nruns: {', '.join(RUNS)} (default: all)",
              file=sys.stderr)
        return 2
    try:
        snapshot(argv[0], argv[1:] or list(RUNS))
    except OSError as exc:
        print(f"snapshot: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
