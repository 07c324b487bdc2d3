"""The typed verdict (swarm_runtime/core/verdict.py): its JSON is verdict.json, key for key; it
reads back to the same verdict; and a damaged one is an error that names the field."""

from __future__ import annotations

import copy
import json
import math
import re
from dataclasses import replace
from pathlib import Path

import pytest

from swarm_runtime.core import jsonio, sim
from swarm_runtime.runtime import launcher
from swarm_runtime.core.errors import EXIT_FAILED, EXIT_NOT_CERTIFIED, EXIT_OK, SwarmError
from swarm_runtime.core.verdict import (COUNTERS, Certificate, DistributedReport, Verdict,
                                        VerdictError)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def reference_verdict(reference, paper):
    return sim.verdict(reference, paper[1])


def through_the_file(v: Verdict) -> Verdict:
    """What a reader of verdict.json gets back."""
    return Verdict.from_json(json.loads(jsonio.dumps(v.to_json())))


def test_a_run_s_verdict_reads_back_as_itself(reference_verdict, paper):
    v = reference_verdict
    ran = paper[1].scenario  # at the tick the design runs
    assert v.ok and v.design_ok and v.ticks == round(ran.horizon / ran.tick)
    assert len(v.tasks) == 16
    assert Verdict.from_json(v.to_json()) == v
    assert through_the_file(v) == v
    assert jsonio.dumps(through_the_file(v).to_json()) == jsonio.dumps(v.to_json())


def test_a_run_that_has_not_reached_a_window_reads_back_too(paper):
    v = sim.verdict(sim.run_lockstep(paper[1], horizon=0.2), paper[1])
    assert all(t.least_robustness is None and not t.evaluated for t in v.tasks)
    assert not v.ok and through_the_file(v) == v


def test_a_non_finite_measurement_is_null_in_the_file_and_nan_back(reference_verdict):
    """jsonio writes NaN as null; the reader makes a measurement NaN again, not None."""
    e = replace(reference_verdict.estimates[0], max_error_over_delta=math.nan)
    v = replace(reference_verdict, estimates=(e,) + reference_verdict.estimates[1:],
                all_pairs_max_xi_over_rho=math.inf)
    text = jsonio.dumps(v.to_json())
    assert json.loads(text)["estimates"][0]["max_error_over_delta"] is None
    back = Verdict.from_json(json.loads(text))
    assert math.isnan(back.estimates[0].max_error_over_delta)
    assert math.isnan(back.all_pairs_max_xi_over_rho)
    assert jsonio.dumps(back.to_json()) == text


def test_the_distributed_verdict_file_reads_back_byte_for_byte(golden):
    """The golden run's verdict.json, written by the world of an earlier version: today's
    reader reads it, and writes it again to the byte."""
    text = (golden.out / "verdict.json").read_text()
    v = Verdict.from_json(json.loads(text))
    assert v.mode == "distributed" and v.scenario == "ring-4-golden" and v.ok
    assert isinstance(v.distributed, DistributedReport) and v.stop_reason == "horizon"
    assert v.ticks == round(golden.scenario.horizon / golden.scenario.tick) == 80
    assert [t.agent for t in v.tasks] == list(golden.scenario.agent_ids)
    assert jsonio.dumps(v.to_json()) == text


@pytest.mark.ci  # the writer's output against the reference: a fresh run, the system tier
def test_the_distributed_verdict_is_the_reference_s_plus_the_world_s_extras(
        distributed, reference_verdict):
    launch, _ = distributed
    v = launch.verdict
    assert v.tasks == reference_verdict.tasks and v.estimates == reference_verdict.estimates
    world = reference_verdict.to_json()
    mine = v.to_json()
    assert list(mine)[:len(world)] == list(world)
    assert list(mine)[len(world):] == ["stop_reason", "received_by", "agents_rejected",
                                       "agent_timing_s"]
    for name in ("ticks", "observer_bound_violations", "estimate_bound_violations",
                 "funnel_violations", "onboard_funnel_violations"):
        assert v.counters[name] == reference_verdict.counters[name], name
    assert {"messages_sent", "deadline_misses", "run_seconds", "timing_s"} <= set(v.counters)


def _fields_of(value, prefix: str = "") -> set[str]:
    """The dotted field names of a verdict's JSON, lists as ``name[]``; the dicts keyed by
    agent id and the open counters stop at their own name."""
    names = set()
    for key, item in value.items():
        name = f"{prefix}{key}"
        names.add(name)
        if key in ("counters", "received_by", "agents_rejected", "agent_timing_s"):
            continue
        if isinstance(item, dict):
            names |= _fields_of(item, f"{name}.")
        elif isinstance(item, list) and item and isinstance(item[0], dict):
            names |= _fields_of(item[0], f"{name}[].")
    return names


def test_docs_name_every_field_of_verdict_json_and_every_known_counter(golden):
    launch = golden
    text = (ROOT / "docs" / "runtime.md").read_text()
    section = text[text.index("## The verdict"):]
    section = section[:section.index("\n## ", 1)] if "\n## " in section[1:] else section
    documented = set(re.findall(r"^\| `([^`]+)` \|", section, flags=re.M))
    assert _fields_of(launch.verdict.to_json()) <= documented
    assert {f"counters.{c}" for c in COUNTERS} <= documented


# --- damaged verdicts ------------------------------------------------------------------

def _delete(key):
    def change(d):
        del d[key]
    return change


def _set(path, value):
    def change(d):
        *head, last = path
        for k in head:
            d = d[k]
        d[last] = value
    return change


DAMAGE = [
    ("missing ok", _delete("ok"), "ok", "missing"),
    ("missing counters", _delete("counters"), "counters", "missing"),
    ("ticks not counted", _set(("counters",), {"messages_sent": 3}), "counters.ticks", "missing"),
    ("ticks a string", _set(("counters", "ticks"), "1000"), "counters.ticks", "integer"),
    ("satisfied a string", _set(("tasks", 3, "satisfied"), "yes"), "tasks[3].satisfied",
     "true or false"),
    ("a task missing its window", lambda d: d["tasks"][0].pop("window"), "tasks[0].window",
     "missing"),
    ("a window of three", _set(("tasks", 1, "window"), [4, 5, 6]), "tasks[1].window",
     "two numbers"),
    ("a used_by of strings", _set(("estimates", 0, "used_by"), [2, "3"]),
     "estimates[0].used_by[1]", "integer"),
    ("a tick of text", _set(("timing", "tick"), "5 ms"), "timing.tick", "number"),
    ("an integrator of a number", _set(("timing", "integrator"), 5), "timing.integrator",
     "string"),
    ("tasks not a list", _set(("tasks",), {"1": {}}), "tasks", "list"),
    ("a bool for a count", _set(("status",), True), "status", "integer"),
    ("an unknown field", _set(("verdict",), "ok"), "verdict", "not a field"),
    ("received_by keyed by name", _set(("received_by",), {"agent-1": {}}), "received_by",
     "agent ids"),
    ("a rejected count of null", _set(("agents_rejected", "3"), None), "agents_rejected.3",
     "integer"),
    ("a distributed run without its stop reason", _delete("stop_reason"), "stop_reason",
     "missing"),
    ("a design status it cannot have", _set(("design_status",), "maybe"), "design_status",
     "expected one of certified, caveat, refused"),
    ("a run held against ok", _set(("run_held",), False), "run_held", "same as ok"),
    ("a certificate kept and void", _set(("certificate", "void_from_s"), 1.5),
     "certificate.premises_kept", "void_from_s"),
    ("a peak robot of text", _set(("certificate", "peak_robot"), "16"),
     "certificate.peak_robot", "integer"),
    ("a certificate without its void time", lambda d: d["certificate"].pop("void_from_s"),
     "certificate.void_from_s", "missing"),
]


@pytest.mark.parametrize("change, field, says", [d[1:] for d in DAMAGE],
                         ids=[d[0] for d in DAMAGE])
def test_a_damaged_verdict_is_an_error_naming_its_field(golden, change, field, says):
    launch = golden
    data = copy.deepcopy(json.loads((launch.out / "verdict.json").read_text()))
    Verdict.from_json(copy.deepcopy(data))  # undamaged, it reads
    change(data)
    with pytest.raises(VerdictError) as caught:
        Verdict.from_json(data)
    assert caught.value.field == field
    assert f"verdict: {field}: " in str(caught.value) and says in str(caught.value)
    assert isinstance(caught.value, SwarmError) and isinstance(caught.value, ValueError)


def test_a_verdict_of_an_older_version_without_its_integrator_reads_as_dopri5(golden):
    """Verdicts written before the world had a choice of integrator ran Dormand-Prince."""
    launch = golden
    data = json.loads((launch.out / "verdict.json").read_text())
    assert Verdict.from_json(copy.deepcopy(data)).timing.integrator == \
        golden.scenario.integrator == "rkc"
    del data["timing"]["integrator"]
    assert Verdict.from_json(data).timing.integrator == "dopri5"


def test_a_verdict_of_an_older_version_without_the_design_s_status_reads_as_before(
        golden):
    """Verdicts written before the three outcomes have no run_held, design_status or
    certificate: they read, and their exit status is the one they had (0 when the run
    and the design's conditions held)."""
    launch = golden
    data = json.loads((launch.out / "verdict.json").read_text())
    for key in ("run_held", "design_status", "certificate"):
        del data[key]
    old = Verdict.from_json(data)
    assert old.design_status is None and old.certificate is None
    assert old.certified == old.design_ok
    assert old.exit_status == (EXIT_OK if old.ok and old.design_ok else EXIT_FAILED)


VOID = Certificate(speed_assumed=3.5, peak_speed=4.1, peak_robot=7, peak_time_s=2.5,
                   void_from_s=1.25, void_robot=7, void_speed=3.52, void_speed_assumed=3.5)
KEPT = Certificate(speed_assumed=3.5, peak_speed=2.6, peak_robot=16, peak_time_s=0.77)


@pytest.mark.parametrize("ok,status,certificate,code", [
    (True, "certified", KEPT, EXIT_OK),
    (True, "caveat", KEPT, EXIT_NOT_CERTIFIED),
    (True, "refused", KEPT, EXIT_NOT_CERTIFIED),   # run anyway, and it held
    (True, "certified", VOID, EXIT_NOT_CERTIFIED),  # held, faster than assumed
    (False, "certified", KEPT, EXIT_FAILED),
    (False, "refused", VOID, EXIT_FAILED),
])
def test_a_run_s_exit_status_is_its_outcome_then_its_design_s(reference_verdict, ok, status,
                                                              certificate, code):
    v = replace(reference_verdict, ok=ok, design_status=status, certificate=certificate,
                design_ok=status != "refused")
    assert v.exit_status == code and v.held == (code == EXIT_OK)
    back = through_the_file(v)
    assert back == v and back.exit_status == code
    assert back.to_json()["run_held"] is ok


def test_a_void_certificate_says_from_when_which_robot_and_how_fast():
    assert not VOID.kept and KEPT.kept
    assert VOID.describe().startswith(
        "void from t = 1.25 s (robot 7 at 3.52 m/s, above the assumed 3.5 m/s")
    assert VOID.to_json()["premises_kept"] is False
    assert Certificate.from_json(json.loads(jsonio.dumps(VOID.to_json()))) == VOID
    assert "top speed 2.6 m/s (robot 16" in KEPT.describe()


@pytest.mark.ci  # the writer's output against the reference: a fresh run, the system tier
def test_the_world_measures_the_speed_premise_as_the_reference_does(distributed,
                                                                    reference_verdict):
    """The world's speed record comes from the same kernels on the same states: the
    distributed run's certificate is the reference's to the bit."""
    v = distributed[0].verdict
    assert v.certificate == reference_verdict.certificate
    c = v.certificate
    assert c.peak_speed is not None and c.peak_time_s is not None and c.peak_robot in range(1, 17)
    # The peak over every right-hand side bounds the mean over a tick from above.
    assert c.peak_speed >= v.max_speed * (1 - 1e-3)


@pytest.mark.parametrize("not_a_verdict", [[], "verdict", None, 3])
def test_what_is_not_an_object_is_not_a_verdict(not_a_verdict):
    with pytest.raises(VerdictError, match="expected an object"):
        Verdict.from_json(not_a_verdict)


@pytest.mark.parametrize("content", ['{"ok": tr', '{"ok": true}', b"\xff\xfe"],
                         ids=["cut-off", "not-a-verdict", "not-text"])
def test_swarm_up_says_why_a_damaged_verdict_file_cannot_be_read(tmp_path, content):
    path = tmp_path / "verdict.json"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    verdict, why = launcher.read_verdict(path)
    assert verdict is None and why.startswith("verdict.json unreadable: ")
    launch = launcher.Launch(run="run-x", out=tmp_path, world_status=0, verdict_error=why)
    assert launch.cut_short
    assert launcher._explain(launch) == f"the world ended with exit status 0 and its {why}"
