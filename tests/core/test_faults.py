"""Faults: records, the deterministic link schedule, and the faulted runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import running_swarm
from swarm_runtime.core import design as designs
from swarm_runtime.core import faults, sim
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.runtime import launcher
from swarm_runtime.core.errors import ScenarioError
from swarm_runtime.tools.analysis.replay import analyze

ROOT = Path(__file__).resolve().parents[2]
from helpers import PAPER16  # noqa: E402 - the shared path
FAULTS = ROOT / "scenarios" / "paper16-faults.toml"
EDGES = ((1, 2), (2, 3), (3, 4))


def schedule(*records, tick=0.01, seed=3):
    return faults.LinkSchedule(tuple(records), EDGES, tick, seed)


def test_a_dropped_link_delivers_nothing_between_start_and_heal():
    s = schedule(faults.Fault("drop", start=0.5, duration=0.2, source=2, target=3))
    assert s.delivery(2, 3, 49) == 49
    assert all(s.delivery(2, 3, k) is None for k in range(50, 70))
    assert s.delivery(2, 3, 70) == 70                  # healed
    assert all(s.delivery(3, 2, k) == k for k in range(40, 80))  # one direction only
    both = schedule(faults.Fault("drop", start=0.5, duration=0.2, source=2, target=3,
                                 direction="both"))
    assert both.delivery(3, 2, 55) is None and both.delivery(2, 3, 55) is None


def test_delay_hands_over_an_older_tick_and_partition_cuts_between_groups():
    s = schedule(faults.Fault("delay", start=0.1, duration=0.1, source=1, target=2, delay=3))
    assert [s.delivery(1, 2, k) for k in (9, 10, 15, 20)] == [9, 7, 12, 20]
    assert s.max_delay == 3
    p = schedule(faults.Fault("partition", start=0.1, duration=0.1, groups=((1, 2), (3, 4))))
    assert p.delivery(2, 3, 12) is None and p.delivery(3, 2, 12) is None
    assert p.delivery(1, 2, 12) == 12 and p.delivery(3, 4, 12) == 12


@pytest.mark.parametrize("loss", [0.05, 0.2, 0.5])
def test_loss_is_seeded_and_near_its_probability(loss):
    f = faults.Fault("loss", start=0.01, duration=50.0, source=1, target=2, loss=loss)
    ticks = range(1, 5001)
    lost = [schedule(f).delivery(1, 2, k) is None for k in ticks]
    assert lost != [schedule(f, seed=4).delivery(1, 2, k) is None for k in ticks]  # seeded
    n = len(lost)
    assert abs(sum(lost) - loss * n) < 5 * np.sqrt(n * loss * (1 - loss))


def test_gilbert_elliott_loss_comes_in_bursts():
    f = faults.Fault("loss", start=0.01, duration=100.0, source=1, target=2, loss=0.05,
                     correlation=0.8)
    s = schedule(f)
    lost = np.array([s.delivery(1, 2, k) is None for k in range(1, 10001)])
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0])))[::2]
    assert runs.mean() == pytest.approx(1 / (1 - 0.8), rel=0.25)  # mean stay in the bad state


@pytest.mark.parametrize("extra, field, words", [
    ('[[faults]]\nkind = "drop"\nsource = 1\ntarget = 9\nstart = 1.0\nduration = 1.0\n',
     "faults[0]", "not a communication link"),
    ('[[faults]]\nkind = "drop"\nsource = 5\ntarget = 9\nstart = 0.0\nduration = 1.0\n',
     "faults[0].start", "tick 1 at the earliest"),
    ('[[faults]]\nkind = "jam"\nsource = 5\ntarget = 9\nstart = 1.0\nduration = 1.0\n',
     "faults[0].kind", "unknown fault kind"),
    ('[[faults]]\nkind = "loss"\nsource = 5\ntarget = 9\nloss = 1.5\nstart = 1.0\nduration = 1.0\n',
     "faults[0].loss", "loss must be in [0, 1]"),
    ('[[faults]]\nkind = "drop"\nsource = 5\ntarget = 9\nstart = 1.0\n',
     "faults[0].duration", "required"),
    ('[[faults]]\nkind = "kill"\nstart = 1.0\nduration = 1.0\n',
     "faults[0].agent", "a kill fault needs agent"),
    ('[[faults]]\nkind = "pause"\nagent = 17\nstart = 1.0\nduration = 1.0\n',
     "faults[0].agent", "agent 17 does not exist"),
])
def test_bad_fault_records_fail_at_load(extra, field, words):
    with pytest.raises(ScenarioError) as info:
        scenario.loads(PAPER16.read_text() + "\n" + extra)
    assert info.value.field == field and words in str(info.value)


@pytest.mark.parametrize("loss, correlation", [(1.0, 0.0), (0.1, 0.0), (0.3, 0.0), (0.6, 0.0),
                                               (0.3, 0.7)])
def test_the_reference_counts_the_drops_of_a_lossy_link(loss, correlation):
    """A link 3 <-> 5 lossy for 0.5 s: 2 * 0.5 s / tick messages cross it then. At loss 1
    every one of them is dropped, a count by hand; at loss p (uncorrelated) the count is
    binomial, within four standard deviations of p times that."""
    text = PAPER16.read_text() + f"""
[[faults]]
kind = "loss"
source = 3
target = 5
direction = "both"
loss = {loss}
correlation = {correlation}
start = 0.1
duration = 0.5
"""
    s = scenario.loads(text)
    d = designs.design(s, verify=False)  # the numbers, not the verdict on them
    result = sim.run_lockstep(d, horizon=0.8)
    s = d.scenario  # at the tick the design runs
    sent = 2 * round(0.5 / s.tick)
    drops = result.counters["link_drops"]
    if loss == 1.0:
        assert drops == sent
    else:
        assert 0 < drops < sent
    if correlation == 0 and loss < 1:
        assert abs(drops / sent - loss) < 4 * (loss * (1 - loss) / sent) ** 0.5 + 0.01


@pytest.fixture(scope="module")
def faulted_run(tmp_path_factory):
    """paper16 with link (5,9) dropped both ways from 2 s to 3 s, shortened to 3.5 s."""
    d = designs.design(scenario.load(FAULTS, horizon=3.5), verify=False)
    s = d.scenario  # at the tick the design runs (it lowers the file's)
    out = tmp_path_factory.mktemp("faults")
    launch = launcher.up(str(FAULTS), s.agent_ids, out=out, progress=False,
                         overrides={"horizon": 3.5})
    return s, launch, np.load(out / "result.npz")


@pytest.mark.ci
def test_the_faulted_distributed_run_equals_the_faulted_reference(faulted_run):
    s, launch, arrays = faulted_run
    reference = sim.run_lockstep(designs.design(scenario.load(FAULTS, horizon=3.5),
                                                verify=False))
    assert launch.verdict is not None and launch.verdict.stop_reason == "horizon"
    assert np.array_equal(arrays["X"], reference.X)
    assert np.array_equal(arrays["X_hat"], reference.X_hat)
    assert np.array_equal(arrays["xi"], reference.xi)
    # The link is down from 2 s to 3 s: one second of ticks, both directions.
    assert reference.counters["link_drops"] == 2 * round(1.0 / s.tick)


@pytest.mark.ci
def test_the_analysis_shows_the_fault_what_it_broke_and_the_recovery(faulted_run, tmp_path):
    s, launch, _ = faulted_run
    report = analyze(launch.out / "recording.mcap", out=tmp_path)
    (fault,) = report.faults
    assert fault.start_s == pytest.approx(2.0) and fault.heal_s == pytest.approx(3.0)
    held = {(l.sender, l.receiver): l.held_ticks for l in report.links}
    down = round(1.0 / s.tick)  # ticks of the one second the link is down
    assert held[(5, 9)] == held[(9, 5)] == down
    assert sum(held.values()) == 2 * down
    assert fault.broken_bounds, "dropping 5-9 starves the estimates relayed over it"
    for b in fault.broken_bounds:
        assert b.first_s >= 2.0 and b.max_error_over_delta >= 1.0 and b.recovered
    assert not fault.tasks_broken
    text = (tmp_path / "report.md").read_text()
    assert "drop on 5<->9 from 2 s to 3 s" in text
    # The recorded scene draws the link red exactly while the agents drop it.
    from swarm_runtime.tools.recording import read_recording
    from swarm_runtime.tools.scene import CUT
    red = {}
    for topic, log_time, m in read_recording(launch.out / "recording.mcap").messages:
        if topic == "/world/scene":
            (links,) = [e for e in m.entities if e.id == "links"]  # a foxglove.SceneUpdate
            red[round(log_time / 1e9 / s.tick)] = any(
                (line.color.r, line.color.g, line.color.b, line.color.a) == CUT
                for line in links.lines)
    down = {k for k in red if 2.0 <= k * s.tick < 3.0 - 1e-9}
    assert down and all(red[k] for k in down) and not any(red[k] for k in set(red) - down)


@pytest.mark.ci
def test_a_fault_sent_to_a_running_swarm_acts_and_the_run_still_equals_the_reference(tmp_path):
    import json
    import subprocess
    import sys

    from swarm_runtime.core.faults import fault_from_json
    from swarm_runtime.tools.recording import read_recording

    out = tmp_path / "run"
    with running_swarm(str(PAPER16), out, "--horizon", "2", "--json", until_tick=30) as proc:
        where = json.loads((out / "run.json").read_text())
        sent = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "fault", "drop",
                               "--run", where["run"], "--connect", where["endpoint"],
                               "--source", "5", "--target", "9", "--both", "--duration", "0.5"],
                              capture_output=True, text=True, cwd=ROOT, timeout=60)
        stdout, _ = proc.communicate(timeout=120)
    assert sent.returncode == 0 and "in force from tick" in sent.stdout, sent.stderr
    verdict = json.loads(stdout)
    (injected,) = verdict["counters"]["faults_injected"]
    # The recording holds the record as it took effect: replay it into the reference.
    rec = read_recording(out / "recording.mcap")
    commands = [(topic, m) for topic, _, m in rec.messages
                if isinstance(m, dict) and m.get("type") == "FaultCommand"]
    # The operator's request and the world's answer are both on the record; the answer
    # (on world/ctl) is what every agent applied.
    assert sorted(topic for topic, _ in commands) == ["/control/faults", "/world/ctl"]
    records = [fault_from_json(m["record"]) for topic, m in commands
               if topic == "/world/ctl"]
    ran = designs.design(scenario.load(PAPER16, horizon=2.0), verify=False).scenario
    assert len(records) == 1 and records[0].start == pytest.approx(injected["tick"] * ran.tick)
    # The run's scenario, at its tick, with the fault it had (designed again with the fault
    # as a time of record, the scenario's own 10 ms could be lowered to another tick).
    s = ran.replace(faults=tuple(records))
    scenario.validate(s)
    reference = sim.run_lockstep(designs.design(s, verify=False))
    arrays = np.load(out / "result.npz")
    assert np.array_equal(arrays["X"], reference.X)
    assert np.array_equal(arrays["X_hat"], reference.X_hat)
    assert reference.counters["link_drops"] > 0


def test_swarm_fault_with_bad_arguments_gives_a_clear_error(capsys):
    from swarm_runtime import cli
    assert cli.main(["fault", "drop", "--run", "x", "--duration", "1"]) == 2
    assert "needs source and target" in capsys.readouterr().err
    assert cli.main(["fault", "loss", "--run", "x", "--source", "1", "--target", "2",
                     "--loss", "2", "--duration", "1"]) == 2
    assert "loss must be in [0, 1]" in capsys.readouterr().err
    assert cli.main(["fault", "partition", "--run", "x", "--groups", "1,a|3",
                     "--duration", "1"]) == 2
    assert "expected groups like" in capsys.readouterr().err
    assert cli.main(["fault", "kill", "--run", "x", "--duration", "1"]) == 2
    assert "a kill fault needs agent" in capsys.readouterr().err
