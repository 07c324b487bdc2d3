"""Make the golden run: the ring of four robots (ring4.toml here: tests/data/ring4.toml with
robot 1's task on robot 3, two hops away, so that an observer estimate is used) run once as
processes by the real runtime, with the recorder, and what it wrote kept here for the
tests that only read a run (the recording's reader, the verdict's, the analysis, the
scene and the viewers' replays, `swarm analyze`):

    python tests/data/golden/make.py

writes, next to this script:

- recording.mcap: the recorder's recording of the run;
- verdict.json: the world's verdict;
- result.npz: the world's arrays (times, states, inputs);
- analysis.json: what `swarm analyze recording.mcap` writes as analysis.json;
- made.json: what made them (the package's version, the scenario, the processes' exit
  statuses), for whoever wonders how old they are.

The files are committed: the tests check that today's readers read a run made earlier,
not only what today's writer writes. Run it again only when the format changes on
purpose (a new protocol or recording version), and commit the new files with that change.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
SCENARIO = HERE / "ring4.toml"
KEPT = ("recording.mcap", "verdict.json", "result.npz")
# A tick of 25 ms instead of the scenario's 10 ms: 80 ticks to the horizon (2 s, the end of
# the task windows [1.5, 2] s), a recording of about 200 kB instead of 500 kB.
OVERRIDES = {"tick": 0.025}


def main() -> int:
    sys.path.insert(0, str(ROOT))
    from importlib.metadata import version

    from swarm_runtime.core.scenarios import scenario
    from swarm_runtime.runtime import design_file, launcher
    from swarm_runtime.tools.analysis.replay import analyze

    with tempfile.TemporaryDirectory(prefix="swarm-golden-") as tmp:
        # A design cache of its own: the run designs from scratch, as a fresh clone does.
        os.environ[design_file.CACHE_ENV] = str(Path(tmp) / "designs")
        out = Path(tmp) / "run"
        s = scenario.load(str(SCENARIO), **OVERRIDES)
        # The path relative to the root: the recording's metadata names no machine's path.
        os.chdir(ROOT)
        launch = launcher.up(str(SCENARIO.relative_to(ROOT)), s.agent_ids, out=out,
                             progress=False, run="golden", overrides=OVERRIDES)
        if launch.verdict is None:
            print(f"the run gave no verdict: {launch.message}", file=sys.stderr)
            return 1
        for name in KEPT:
            shutil.copyfile(out / name, HERE / name)
        # Relative too, as `swarm analyze tests/data/golden/recording.mcap` names it.
        report = analyze((HERE / "recording.mcap").relative_to(ROOT),
                         out=Path(tmp) / "analysis")
        shutil.copyfile(Path(tmp) / "analysis" / "analysis.json", HERE / "analysis.json")
    made = {"package_version": version("swarm-runtime"), "scenario": "tests/data/golden/ring4.toml",
            "overrides": OVERRIDES, "run": "golden", "ok": launch.verdict.ok,
            "ticks": launch.verdict.ticks, "analysis_complete": report.complete}
    (HERE / "made.json").write_text(json.dumps(made, indent=2) + "\n")
    for name in (*KEPT, "analysis.json", "made.json"):
        print(f"{name}: {(HERE / name).stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
