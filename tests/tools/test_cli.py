"""The ``swarm`` command as a user runs it: output, JSON, exit status, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarm_runtime import cli
from swarm_runtime.core import design as designs
from swarm_runtime.core.scenarios import scenario

from helpers import PAPER16_PATH as PAPER16  # noqa: E402 - the shared paths
from helpers import RING4_PATH as RING4  # noqa: E402
from helpers import strict_json  # noqa: E402


def run(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_graph_json_has_the_documented_keys(capsys):
    code, out, _ = run(capsys, "graph", PAPER16, "--json")
    assert code == 0
    report = json.loads(out)
    assert report["k"] == 3
    assert report["khop"]["2"] == [4, 5, 6, 9]
    assert report["khop"]["16"] == [11, 12, 13]
    clusters = [frozenset(c) for c in report["clusters"]]
    assert set(clusters) == {frozenset({1, 2, 3, 4}), frozenset({6}), frozenset({7, 8}),
                             frozenset({5, 9, 10, 11, 12, 13}), frozenset({14, 15, 16})}
    edges = {(clusters[a], clusters[b]) for a, b in report["cluster_edges"]}
    V = {n: frozenset(s) for n, s in {1: {1, 2, 3, 4}, 2: {6}, 3: {7, 8},
                                      4: {5, 9, 10, 11, 12, 13}, 5: {14, 15, 16}}.items()}
    assert edges == {(V[1], V[2]), (V[1], V[4]), (V[3], V[2]), (V[2], V[4]), (V[4], V[5])}
    assert set(report["m_min_eigenvalue"]) == {str(i) for i in range(1, 17)}
    assert all(v > 0 for v in report["m_min_eigenvalue"].values())


def test_graph_table(capsys):
    code, out, _ = run(capsys, "graph", PAPER16)
    assert code == 0
    assert "clusters: C1={1, 2, 3, 4}" in out
    assert "2->5 2->6 6->10 8->6 10->14 13->16" in out


def test_design_json_and_verdict(capsys):
    code, out, _ = run(capsys, "design", PAPER16, "--json")
    d = json.loads(out)
    assert code == {"certified": 0, "caveat": 4}[d["status"]]  # the case study: not refused
    assert d["ok"] is True and d["certified"] == (d["status"] == "certified")
    assert len(d["observer"]) == 90 and len(d["tasks"]) == 16
    assert all(c["ok"] for c in d["checks"])
    assert all(r >= 1.0 for r in d["admissible_ratio"].values())  # Proposition 1
    code, out, _ = run(capsys, "design", PAPER16)
    certified = "verdict: every condition holds: certified" in out
    assert code == (0 if certified else 4) and certified == d["certified"]
    assert certified or "verdict: not certified: " in out


def test_design_reports_a_failed_condition(capsys, tmp_path):
    text = Path(PAPER16).read_text()
    # A hand-set rho_max above rho_opt for phi_3 (rho_opt = 7.05).
    text = text.replace('formula = "G[4,5](|p3 - [-1.175, -1.618]|^2 <= 7.05)"',
                        'formula = "G[4,5](|p3 - [-1.175, -1.618]|^2 <= 7.05)"\n'
                        'funnel = { rho_max = 9.0 }')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code, out, _ = run(capsys, "design", str(path))
    assert code == 1
    assert "FAILED 0 < rho_max < rho_opt for phi_3" in out


def test_sim_continuous_verdict_and_exit_status(capsys):
    code, out, _ = run(capsys, "sim", PAPER16, "--mode", "continuous", "--json")
    v = json.loads(out)
    certified = v["design_status"] == "certified" and v["certificate"]["premises_kept"]
    assert code == (0 if certified else 4)  # it held: on a certified design, or on none
    assert v["ok"] and v["run_held"] and v["mode"] == "continuous"
    assert len(v["tasks"]) == 16 and all(t["satisfied"] for t in v["tasks"])
    assert all(e["max_error_over_delta"] < 1 for e in v["estimates"])


def test_sim_fails_when_the_window_is_never_reached(capsys):
    code, out, _ = run(capsys, "sim", RING4, "--horizon", "0.5")  # its windows: [1.5, 2]
    assert code == 1
    assert "verdict: FAILED" in out


def test_bad_inputs_are_named(capsys, tmp_path):
    code, _, err = run(capsys, "graph", str(tmp_path / "missing.toml"))
    assert code == 2 and "cannot read scenario file" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(PAPER16).read_text().replace("tick = 0.01 ", "tick = \"fast\" "))
    code, _, err = run(capsys, "design", str(bad))
    assert code == 2 and "tick" in err and "expected a number" in err
    code, _, err = run(capsys, "sim", PAPER16, "--substep", "0.5")
    assert code == 2 and "substep" in err and "command-line override" in err


def test_bad_flag_value_exits_2():
    proc = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "sim", PAPER16,
                           "--tick", "-1"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "--tick" in proc.stderr and "expected a positive number" in proc.stderr


def test_output_piped_into_a_reader_that_stops_early_is_no_traceback():
    """`swarm design FILE --json | head -1`: the pipe closes while we print (the JSON is
    100 kB, more than a pipe holds, so the write after the close must fail)."""
    cmd = [sys.executable, "-m", "swarm_runtime.cli", "design", PAPER16, "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.readline()
    proc.stdout.close()  # the reader is gone
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err


def test_an_out_path_that_is_a_file_is_named(capsys, tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("")
    code, _, err = run(capsys, "certs", str(taken), PAPER16)
    assert code == 2 and f"swarm certs: error: {taken}" in err and "exists" in err.lower()


def test_a_port_in_use_is_refused_before_anything_starts(capsys, tmp_path):
    import socket
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, _, err = run(capsys, "up", PAPER16, "--port", str(port), "--out",
                           str(tmp_path / "run"))
    assert code == 2 and f"--port: port {port} on 127.0.0.1 is not free" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("argv", [
    ["sim", RING4, "--horizon", "0.2", "--json"],  # no task window reached yet
    ["design", PAPER16, "--json"],
    ["graph", PAPER16, "--json"],
], ids=["sim-short", "design", "graph"])
def test_every_json_output_is_strict_json(capsys, argv):
    code, out, _ = run(capsys, *argv)
    assert code in (0, 1, 4)
    report = strict_json(out)
    if argv[0] == "sim":
        assert all(t["least_robustness"] is None and not t["evaluated"]
                   for t in report["tasks"])


def test_the_verdict_file_is_strict_json(golden):
    """verdict.json as the golden run's world wrote it (analysis.json: test_recording)."""
    strict_json((golden.out / "verdict.json").read_text())


@pytest.mark.ci  # a run of its own (the one robot's recording): the system tier
def test_a_one_robot_run_is_analysed(capsys, tmp_path):
    """No links and no estimates: the analysis says so instead of failing on max([])."""
    from swarm_runtime.runtime import launcher
    from swarm_runtime.core.scenarios import scenario
    path = str(Path(__file__).resolve().parents[1] / "data" / "one_robot.toml")
    launch = launcher.up(path, scenario.load(path).agent_ids, out=tmp_path / "run",
                         progress=False)
    assert launch.world_status == 0, launch.message
    code, out, err = run(capsys, "analyze", str(tmp_path / "run" / "recording.mcap"),
                         "--out", str(tmp_path / "report"))
    assert code == 0 and "0 estimates: none to check" in out
    assert (tmp_path / "report" / "agent1_fig4d_task_funnel.png").exists()


@pytest.mark.ci  # swarm bench runs the swarm: the system tier
def test_bench_counts_the_tick_the_design_runs_not_the_one_the_file_asks():
    """observer-floor-6 over 0.1 s with a 100 ms tick: its design certifies about 55 ms and
    runs at the largest tick under it that puts the 0.1 s horizon on a tick (1/20 s). The
    real-time factor is simulated time over wall time at the tick that ran."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "bench",
                           str(root / "tests" / "data" / "observer-floor-6.toml"), "--horizon",
                           "0.1", "--tick", "0.1", "--json"], capture_output=True, text=True,
                          cwd=root, timeout=300)
    f = json.loads(done.stdout)
    ran = designs.design(scenario.load(str(root / "tests" / "data" / "observer-floor-6.toml"),
                                       horizon=0.1, tick=0.1))  # as the bench ran it
    assert ran.requested_tick == pytest.approx(0.1) and ran.scenario.tick < ran.tick_certified
    assert f["tick_s"] == pytest.approx(ran.scenario.tick)
    assert f["ticks"] == round(0.1 / f["tick_s"])
    simulated = f["ticks"] * f["tick_s"]  # [s]: the horizon on whole ticks
    assert f["real_time_factor"] == pytest.approx(simulated / f["distributed_lockstep_s"])


@pytest.mark.ci  # swarm bench runs the swarm: the system tier
def test_bench_of_a_generated_swarm_prints_its_figures_memory_included(tmp_path):
    """`swarm bench --agents N --json`: the reference and the distributed run of the same
    generated grid, the start-up, the CPU split and every process's memory."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "bench", "--agents", "4",
                           "--horizon", "0.5", "--json"], capture_output=True, text=True,
                          cwd=root, timeout=300)
    f = json.loads(done.stdout)
    ticks = round(0.5 / f["tick_s"])
    assert f["agents"] == 4 and f["ticks"] == ticks and f["distributed_ticks"] == ticks
    assert f["reference_ticks_per_s"] > 0 and f["distributed_ticks_per_s"] > 0
    assert 0 < f["distributed_startup_s"] < f["distributed_wall_s"]
    cpu = f["cpu_ms_per_tick"]
    assert 0 < cpu["world_zenoh_threads"] < cpu["world"] and 0 < cpu["zenoh_share"] < 1
    # Of the main threads: the laws (agents), the physics (world) and the bus's Python side,
    # which add up, with Zenoh's threads, to the run's CPU.
    assert 0 < cpu["laws"] < cpu["agents"] and 0 < cpu["physics"] < cpu["world"]
    assert cpu["bus_python"] > 0
    assert cpu["laws"] + cpu["physics"] + cpu["bus_python"] + cpu["zenoh_threads"] == \
        pytest.approx(cpu["world"] + cpu["agents"])
    peaks = f["memory"]["peak_rss_mb"]
    assert set(peaks) == {"world", "agent-1", "agent-2", "agent-3", "agent-4"}
    # Shared pages are split among their sharers in a proportional set: never more than
    # the processes' resident sets added up.
    assert 0 < f["memory"]["pss_total_mb"] <= sum(peaks.values())


@pytest.mark.parametrize("argv,says", [
    (["bench"], "give a scenario file or --agents N"),
    (["bench", PAPER16, "--agents", "4"], "give a scenario file or --agents N"),
    (["bench", "--agents", "0"], "expected a positive whole number"),
])
def test_bench_refuses_what_it_cannot_run(argv, says, capsys):
    code, _, err = run(capsys, *argv)  # main() itself: an exception would fail the test
    assert code == 2 and says in err


# Every command that writes a file, given a path it cannot write: exit 2, the path named.
UNWRITABLE = [
    ("design", PAPER16, "--save", "/proc/none/cache"),
    ("layout", PAPER16, "--out", "/proc/none/layout.json"),
    ("scenario", "random", "--agents", "6", "--out", "/proc/none/s.toml"),
    ("certs", "/proc/none/certs", PAPER16),
    ("up", PAPER16, "--out", "/proc/none/run"),
    ("up", PAPER16, "--save", "/proc/none/run.rrd"),
    ("analyze", "{recording}", "--out", "/proc/none/report"),
    ("replay", "{recording}", "--save", "/proc/none/replay.rrd"),
]


@pytest.fixture(scope="module")
def recorded(golden):
    return str(golden.path)


@pytest.mark.parametrize("argv", UNWRITABLE, ids=lambda a: " ".join(a[:1] + a[2:3]))
def test_every_command_names_a_path_it_cannot_write(argv, recorded, capsys):
    argv = [a.replace("{recording}", recorded) for a in argv]
    code, _, err = run(capsys, *argv)  # main() itself: an exception would fail the test
    assert code == 2, err
    assert "/proc/none" in err


# Every command that prints, with its reader gone before the first line (`| head -0`).
PRINTING = [
    ("graph", PAPER16), ("design", PAPER16), ("layout", PAPER16),
    ("scenario", "random", "--agents", "6"), ("sim", PAPER16, "--horizon", "0.1"),
    ("analyze", "{recording}"), ("analyze", "{recording}", "--json"), ("--help",),
]


@pytest.mark.ci
@pytest.mark.parametrize("argv", PRINTING, ids=lambda a: " ".join(a[:1] + a[2:3]))
def test_every_command_survives_a_reader_that_is_gone(argv, recorded):
    import os
    argv = [a.replace("{recording}", recorded) for a in argv]
    read, write = os.pipe()
    os.close(read)  # the reader went away before anything was printed
    try:
        proc = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", *argv],
                              stdout=write, stderr=subprocess.PIPE, text=True, timeout=300)
    finally:
        os.close(write)
    assert proc.returncode in (0, 141), proc.stderr  # 141: as a tool killed by SIGPIPE
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr


def test_a_secure_run_does_not_serve_rerun_to_every_interface(capsys):
    code, _, err = run(capsys, "up", PAPER16, "--secure", "--serve")
    assert code == 2 and "--serve" in err and "secure run cannot serve" in err


def test_a_command_that_needs_a_left_out_module_says_which(tmp_path):
    """The container's runtime image has no scipy: `swarm graph` names it, no traceback."""
    fake = tmp_path / "scipy"
    fake.mkdir()
    (fake / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'scipy'\", name='scipy')\n")
    import os
    proc = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "graph", PAPER16],
                          capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, PYTHONPATH=str(tmp_path)))
    assert proc.returncode == 2, proc.stderr
    assert "this needs scipy" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("argv,scenario,secure,rerun", [
    (["up", "--secure", PAPER16], PAPER16, "", None),
    (["up", "--secure", "certs", PAPER16], PAPER16, "certs", None),
    (["up", "--save", "x.rrd", PAPER16], PAPER16, None, ["save", "x.rrd"]),
    (["up", "--spawn", PAPER16], PAPER16, None, ["spawn"]),
    (["up", "--serve", PAPER16], PAPER16, None, ["serve"]),
    (["up", "--rerun-connect", PAPER16], PAPER16, None, ["connect"]),
    (["up", PAPER16, "--serve", "9000"], PAPER16, None, ["serve", "9000"]),
    # --rerun MODE of earlier versions: the same, and the scenario after it stays its own
    (["up", "--rerun", "save", "x.rrd", PAPER16], PAPER16, None, ["save", "x.rrd"]),
    (["up", "--rerun", "spawn", PAPER16], PAPER16, None, ["spawn"]),
    (["up", "--rerun", "serve", PAPER16], PAPER16, None, ["serve"]),
    (["up", PAPER16, "--rerun", "serve", "9000"], PAPER16, None, ["serve", "9000"]),
    (["up", "--rerun", "connect", "rerun+http://h:1/proxy", PAPER16], PAPER16, None,
     ["connect", "rerun+http://h:1/proxy"]),
])
def test_a_scenario_written_after_secure_or_rerun_is_the_scenario(argv, scenario, secure,
                                                                   rerun, capsys):
    args = cli.parse_args(argv)
    cli.reclaim_scenario(args)
    assert (args.scenario, args.secure, args.rerun) == (scenario, secure, rerun)
    # The old shape works, and says what replaces it.
    assert ("deprecated" in capsys.readouterr().err) == ("--rerun" in argv)


@pytest.mark.parametrize("argv,rerun", [
    (["replay", "--save", "x.rrd", "rec.mcap"], ["save", "x.rrd"]),
    (["replay", "rec.mcap", "--save", "x.rrd"], ["save", "x.rrd"]),
    (["replay", "--serve", "rec.mcap"], ["serve"]),
    (["replay", "--connect", "rec.mcap"], ["connect"]),
    (["replay", "--rerun", "save", "x.rrd", "rec.mcap"], ["save", "x.rrd"]),
])
def test_a_recording_written_after_a_rerun_flag_is_the_recording(argv, rerun):
    args = cli.parse_args(argv)
    cli.reclaim_scenario(args)
    assert (args.recording, args.rerun) == ("rec.mcap", rerun)


@pytest.mark.parametrize("argv,says", [
    (["replay", "rec.mcap", "--spawn", "--save", "x.rrd"], "not allowed with argument"),
    (["replay", "rec.mcap"], "one of the arguments --spawn"),
])
def test_replay_takes_one_rerun_flag(argv, says, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.parse_args(argv)
    assert exc.value.code == 2 and says in capsys.readouterr().err


@pytest.mark.parametrize("argv,scenario,secure", [
    (["bench", "--secure", PAPER16], PAPER16, ""),
    (["bench", PAPER16, "--secure"], PAPER16, ""),
    (["bench", "--secure", "certs", PAPER16], PAPER16, "certs"),
    (["bench", PAPER16], PAPER16, None),
])
def test_bench_takes_secure_as_up_does(argv, scenario, secure):
    """--secure [DIR] on both commands that start a run: the certificates in DIR, or ("")
    a throwaway authority."""
    args = cli.build_parser().parse_args(argv)
    cli.reclaim_scenario(args)
    assert (args.scenario, args.secure) == (scenario, secure)


@pytest.mark.parametrize("argv", [["up"], ["up", "--secure"], ["up", "--spawn"],
                                  ["up", "--rerun", "spawn"]])
def test_swarm_up_without_a_scenario_says_so(argv, capsys):
    assert cli.main(argv) == 2
    assert "no scenario file: swarm up FILE.toml" in capsys.readouterr().err


@pytest.mark.ci  # a paced run of the swarm: the system tier
def test_pace_holds_the_run_to_real_time(tmp_path):
    """`swarm up --pace X`: the world sends tick k no sooner than k * tick / X after tick
    0, so the lockstep lasts at least (K - 1) ticks of wall time at X = 1, however fast
    the machine; the wait is reported as its own phase."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "up", RING4,
                           "--horizon", "0.3", "--pace", "1", "--no-record", "--quiet",
                           "--json", "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, cwd=root, timeout=300)
    v = json.loads(done.stdout)
    ticks, tick = v["counters"]["ticks"], v["timing"]["tick"]
    assert v["stop_reason"] == "horizon" and ticks == round(0.3 / tick)
    assert v["counters"]["run_seconds"] >= (ticks - 1) * tick
    assert v["counters"]["timing_s"]["realtime_wait"] > 0


def test_a_bad_pace_is_named(tmp_path, monkeypatch, capsys):
    """A world refuses a pace that is no number of at least 0.001; `swarm up` refuses it
    before anything starts, and always tells its world the pace it was given."""
    root = Path(__file__).resolve().parents[2]
    bad = subprocess.run([sys.executable, "-m", "swarm_runtime.runtime.world", "--scenario",
                          RING4, "--pace", "-1"], capture_output=True, text=True, cwd=root,
                         timeout=60)
    assert bad.returncode == 2 and "--pace (or $SWARM_PACE): expected a number of at least" \
        in bad.stderr and "got '-1'" in bad.stderr
    assert "Traceback" not in bad.stderr
    # swarm up refuses a pace whose sleep would overflow, and always tells its world the
    # pace it was given, so a $SWARM_PACE meant for a compose run never paces it (or a
    # bench).
    with pytest.raises(SystemExit) as refused:  # argparse's refusal
        cli.main(["up", RING4, "--pace", "1e-12"])
    assert refused.value.code == 2 and "at least 0.001" in capsys.readouterr().err
    from swarm_runtime.runtime.launcher import process_commands
    world = process_commands(RING4, (1, 2), "r", 7447, tmp_path, 10.0)["world"]
    assert world[world.index("--pace") + 1] == "max"
    # $SWARM_PACE (the compose file's): "max" is as fast as it goes, a word is an error.
    from swarm_runtime.runtime.flags import pace_from
    from swarm_runtime.runtime.world import build_parser
    for value, want in (("max", None), ("0.5", 0.5)):
        monkeypatch.setenv("SWARM_PACE", value)
        assert pace_from(build_parser().parse_args(["--scenario", RING4]).pace) == want
    monkeypatch.setenv("SWARM_PACE", "fast")
    bad = subprocess.run([sys.executable, "-m", "swarm_runtime.runtime.world", "--scenario",
                          RING4], capture_output=True, text=True, cwd=root, timeout=60)
    assert bad.returncode == 2 and "--pace (or $SWARM_PACE)" in bad.stderr and "'fast'" \
        in bad.stderr


# --- three outcomes, three exit statuses ----------------------------------------------

ONE_ROBOT = Path(__file__).resolve().parents[1] / "data" / "one_robot.toml"
GOAL = 'formula = "F[1, 2](|p1 - [0.5, 0.5]|^2 <= 2.43)"'
# The one-robot scenario three ways: as it is (certified); with an avoidance conjunct far
# from its path (a '>=' conjunct is convex: Theorem 2 says nothing of the task, which is
# designed on a caveat); with a hand-set rho_max above rho_opt = 2.43 (refused). Each of
# them runs, and holds.
OUTCOMES = {
    "certified": (GOAL, GOAL),
    "caveat": (GOAL, GOAL.replace("<= 2.43)", "<= 2.43 & |p1 - [5, 5]|^2 >= 1)")),
    "refused": (GOAL, GOAL + "\nfunnel = { rho_max = 3.0 }"),
}


def one_robot(tmp_path, outcome: str, extra: str = "") -> str:
    old, new = OUTCOMES[outcome]
    text = ONE_ROBOT.read_text()
    assert old in text
    path = tmp_path / f"one-{outcome}.toml"
    path.write_text(text.replace(old, new) + extra)
    return str(path)


@pytest.mark.parametrize("outcome,code,words", [
    ("certified", 0, "verdict: every condition holds: certified"),
    ("caveat", 4, "verdict: not certified: 1 condition(s) hold only on a caveat"),
    ("refused", 1, "verdict: refused: 1 failed"),
])
def test_swarm_design_exits_by_its_outcome(capsys, tmp_path, outcome, code, words):
    path = one_robot(tmp_path, outcome)
    got, out, _ = run(capsys, "design", path, "--json")
    d = json.loads(out)
    assert (got, d["status"]) == (code, outcome)
    assert d["certified"] == (outcome == "certified") and d["ok"] == (outcome != "refused")
    got, out, _ = run(capsys, "design", path)
    assert got == code and out.rstrip().splitlines()[-1].startswith(words)


@pytest.mark.parametrize("outcome,code,first,design", [
    ("certified", 0, "one: lockstep", "design: certified"),
    ("caveat", 4, "design: not certified (1 caveat): the run below is an experiment, not a "
     "guarantee", "design: not certified (some conditions hold only on a caveat)"),
    ("refused", 4, "design: refused (1 condition failed, below): running it anyway",
     "design: refused (a condition failed; run anyway)"),
])
def test_swarm_sim_keeps_the_run_s_outcome_apart_from_the_design_s(capsys, tmp_path, outcome,
                                                                   code, first, design):
    """Each run holds every task and bound; it exits 0 only on the certified design, and
    a refused design's run that held does not print the FAILED of a run that failed."""
    path = one_robot(tmp_path, outcome)
    got, out, err = run(capsys, "sim", path)
    lines = out.splitlines()
    assert got == code, out + err
    assert lines[0].startswith(first)
    assert "run: held: every task satisfied and every observer bound held" in lines
    assert design in lines and "FAILED" not in out
    assert lines[-1] == ("verdict: held, on a certified design with every premise kept"
                         if code == 0 else
                         "verdict: held, but nothing certifies it: the design "
                         + ("holds only on a caveat" if outcome == "caveat" else "is refused"))
    got, out, _ = run(capsys, "sim", path, "--json")
    v = json.loads(out)
    assert got == code and v["ok"] and v["run_held"] and v["design_status"] == outcome
    assert v["design_ok"] == (outcome != "refused") and v["certificate"]["premises_kept"]


def test_swarm_sim_exits_1_for_a_run_that_fails_on_a_certified_design(capsys):
    code, out, _ = run(capsys, "sim", RING4, "--horizon", "0.5")  # its windows: [1.5, 2]
    lines = out.splitlines()
    assert code == 1 and lines[-1] == "verdict: FAILED"
    assert "design: certified" in lines and lines[0].startswith("ring-4: lockstep")
    assert any(line.startswith("run: FAILED") for line in lines)
    code, out, _ = run(capsys, "sim", RING4, "--horizon", "0.5", "--json")
    v = json.loads(out)
    assert code == 1 and not v["run_held"] and v["design_status"] == "certified"


@pytest.mark.parametrize("mode", ["lockstep", "continuous"])
def test_a_run_faster_than_its_certificate_assumes_voids_it(capsys, tmp_path, mode):
    """[design] speed 0.5 m/s: the design assumes 1.25 times the robot's 0.66 m/s at t = 0
    (0.83 m/s), and certifies the design (one robot, no estimate: no tick to lower). The
    law later drives it at up to 1.17 m/s: every task holds, but from about 0.44 s the
    certificate's premise is broken, so nothing certifies the run."""
    path = one_robot(tmp_path, "certified", "\n[design]\nspeed = 0.5\n")
    got, out, _ = run(capsys, "design", path, "--json")
    d = json.loads(out)
    assumed = d["tick"]["speed"]
    assert got == 0 and d["status"] == "certified" and 0.5 < assumed < 1.0
    code, out, _ = run(capsys, "sim", path, "--mode", mode)
    lines = out.splitlines()
    assert code == 4 and lines[0].startswith("one: ")  # the design itself is certified
    assert "run: held: every task satisfied and every observer bound held" in lines
    assert "design: certified" in lines
    verdict = lines[-1]
    assert verdict.startswith("verdict: held, but nothing certifies it: the certificate is "
                              "void from t = ")
    assert "(robot 1 at " in verdict and f"above the assumed {assumed:.4g} m/s" in verdict
    code, out, _ = run(capsys, "sim", path, "--mode", mode, "--json")
    c = json.loads(out)["certificate"]
    assert code == 4 and not c["premises_kept"] and c["void_robot"] == 1
    assert 0.2 < c["void_from_s"] < 1.0 and c["void_speed"] > assumed == c["void_speed_assumed"]
    assert c["peak_speed"] > assumed and c["void_from_s"] < c["peak_time_s"]
    assert f"t = {c['void_from_s']:.4g} s" in verdict


@pytest.mark.ci  # a run of its own, to its verdict: the system tier
def test_swarm_up_on_a_design_on_a_caveat_says_so_first_and_exits_4(capsys, tmp_path):
    path = one_robot(tmp_path, "caveat")
    code, out, err = run(capsys, "up", path, "--out", str(tmp_path / "run"), "--no-record")
    lines = out.splitlines()
    assert code == 4, err
    assert lines[0] == ("design: not certified (1 caveat): the run below is an experiment, "
                        "not a guarantee")
    assert "run: held: every task satisfied and every observer bound held" in lines
    assert lines.index("verdict: held, but nothing certifies it: the design holds only on a "
                       "caveat") > 0
    v = json.loads((tmp_path / "run" / "verdict.json").read_text())
    assert v["design_status"] == "caveat" and v["run_held"]
    assert "nothing certifies it" in err.splitlines()[-1]
