"""``swarm compose`` of a scenario other than the case study, run in podman to its verdict.

The container tier runs it (``.ci/containers``, after it has made the base images): as
root, with podman and podman-compose, and the base image in ``SWARM_BASE_IMAGE`` (and the
runtime stage's in ``SWARM_RUNTIME_BASE_IMAGE``, if set). Elsewhere it is skipped and says
why, unless ``SWARM_CONTAINERS=required``, as the container tier sets: then a missing
prerequisite fails it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from swarm_runtime.core.verdict import Verdict

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "scenarios/grid64.toml"

pytestmark = [pytest.mark.ci, pytest.mark.containers]


def missing_prerequisite() -> str | None:
    """Why podman cannot run the stack here, or None."""
    for tool in ("podman", "podman-compose"):
        if shutil.which(tool) is None:
            return f"no {tool}"
    base = os.environ.get("SWARM_BASE_IMAGE")
    if not base:
        return "no SWARM_BASE_IMAGE (the container tier, .ci/containers, sets it)"
    if subprocess.run(["podman", "image", "exists", base]).returncode != 0:
        return f"no image {base} (.ci/containers makes it)"
    return None


@pytest.fixture(scope="module")
def podman():
    why = missing_prerequisite()
    if why is not None:
        if os.environ.get("SWARM_CONTAINERS") == "required":
            pytest.fail(why)
        pytest.skip(why)


def test_swarm_compose_of_the_64_robot_grid_runs_in_podman_to_its_verdict(podman, tmp_path):
    run = "compose-grid64"
    out = ROOT / "runs" / run
    shutil.rmtree(out, ignore_errors=True)
    # The processes run as uid 10001: the mounted runs/ must let them write.
    (ROOT / "runs").mkdir(exist_ok=True)
    os.chmod(ROOT / "runs", 0o1777)
    compose = tmp_path / "grid64.yml"
    made = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "compose", SCENARIO,
                           "--out", str(compose), "--run", run], cwd=ROOT,
                          capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    services = yaml.safe_load(compose.read_text())["services"]
    image = services["world"]["image"]
    # The image as compose would build it, on the container tier's base images.
    args = {**services["world"]["build"]["args"], "BASE": os.environ["SWARM_BASE_IMAGE"],
            "RUNTIME_BASE": os.environ.get("SWARM_RUNTIME_BASE_IMAGE")
            or os.environ["SWARM_BASE_IMAGE"]}
    built = subprocess.run(["podman", "build", "--quiet", "--target", "runtime", "-t", image,
                            *(f"--build-arg={k}={v}" for k, v in args.items()), str(ROOT)],
                           capture_output=True, text=True)
    assert built.returncode == 0, built.stderr[-3000:]
    project = ["-p", f"swarm-grid64-{os.getpid()}", "-f", str(compose)]
    # Into a file, not a pipe: podman-compose 1.0.3 returns when the world exits, but leaves
    # the router running, and its output would hold a pipe open until `down`.
    log_file = tmp_path / "up.log"
    try:
        with open(log_file, "w") as log_out:
            up = subprocess.run(["podman-compose", *project, "up", "--no-build",
                                 "--exit-code-from", "world"], stdout=log_out,
                                stderr=subprocess.STDOUT, timeout=1200)
    finally:
        subprocess.run(["podman-compose", *project, "down", "-v"], capture_output=True)
    # What the services said, without the world's progress lines: why one of them ended.
    log = "\n".join(line for line in log_file.read_text().splitlines()
                    if " ticks/s" not in line and not line.startswith("podman "))[-6000:]
    verdict_file = out / "verdict.json"
    assert verdict_file.exists(), log
    v = Verdict.from_json(json.loads(verdict_file.read_text()))
    # The grid's design is certified (swarm design) and the run holds to the horizon;
    # compose's exit status is the world's verdict, and the recording says the same.
    assert v.stop_reason == "horizon" and v.ok, (v.stop_reason, log)
    assert up.returncode == v.exit_status, log
    assert v.counters["deadline_misses"] == 0
    from swarm_runtime.tools.analysis.replay import analyze
    report = analyze(out / "recording.mcap")
    assert report.complete and report.ok and report.ticks_recorded == v.ticks + 1  # 0..K
