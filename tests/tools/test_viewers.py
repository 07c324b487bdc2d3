"""The viewers and the reports as a robotics engineer meets them: a Rerun viewer that cannot
start is an error before tick 0 (never a stalled world), a recorder that dies at its start
ends the run at once, Rerun's own flag shapes, ``--json`` on every command that reports,
progress that writes no ``\\r`` into a pipe, and tables that line up for two-digit ids."""

from __future__ import annotations

import json
import os
import pty
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm_runtime.core.errors import FlagError

from swarm_runtime import cli
from swarm_runtime.runtime import launcher
from swarm_runtime.tools import live

from helpers import PAPER16_PATH as PAPER16  # noqa: E402 - the shared paths
from helpers import RING4_PATH as RING4  # noqa: E402
from helpers import running_swarm  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SWARM = str(Path(sys.executable).parent / "swarm")  # as installed, not activated
NO_VIEWER_PATH = "/usr/bin:/bin"  # a PATH without the venv's bin, where `rerun` is


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dead_url() -> str:
    return live.viewer_url(free_port())


def swarm(*argv, env=None, timeout=300, stdin=None, stderr=subprocess.PIPE, cwd=ROOT):
    return subprocess.run([SWARM, *argv], stdout=subprocess.PIPE, stderr=stderr, text=True,
                          env=env, timeout=timeout, cwd=cwd, stdin=stdin)


# --- a viewer that cannot start --------------------------------------------------------

@pytest.mark.ci  # with a display, a run of its own: the system tier
def test_spawn_without_rerun_on_path_starts_the_venvs_viewer_or_fails_before_tick_0(tmp_path):
    """`swarm up --spawn` run as .venv/bin/swarm, not activated: the viewer is the venv's
    (not looked for on PATH). On a machine without a display it cannot open its window:
    one line, exit 2, within seconds and before any process of the run starts."""
    out = tmp_path / "run"
    env = dict(os.environ, PATH=NO_VIEWER_PATH, RERUN_ANALYTICS="false")
    began = time.monotonic()
    done = swarm("up", RING4, "--horizon", "0.3", "--out", str(out), "--spawn", "--quiet",
                 env=env, timeout=120)
    took = time.monotonic() - began
    assert shutil.which("rerun", path=NO_VIEWER_PATH) is None  # the premise: not on PATH
    if done.returncode == 2:  # no display: the viewer said why, and nothing started
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("swarm up: error: --spawn: "), lines
        assert str(Path(sys.executable).parent / "rerun") in lines[0]  # the venv's viewer
        assert "Traceback" not in done.stderr
        assert not (out / "world.log").exists() and not (out / "verdict.json").exists()
        assert took < live.VIEWER_START + live.VIEWER_SETTLE + 20, took  # never the barrier
    else:  # a display: the venv's viewer started, and the run ran to its horizon
        assert done.returncode in (0, 4), done.stderr
        assert "the Rerun viewer listens at" not in done.stderr  # --quiet
        assert json.loads((out / "verdict.json").read_text())["counters"]["ticks"] > 0


def test_the_viewer_is_the_one_beside_the_interpreter(monkeypatch, tmp_path):
    """Not PATH's first: rerun-sdk's viewer matches the SDK's version."""
    elsewhere = tmp_path / "bin"
    elsewhere.mkdir()
    other = elsewhere / "rerun"
    other.write_text("#!/bin/sh\nexit 1\n")
    other.chmod(0o755)
    monkeypatch.setenv("PATH", str(elsewhere))
    assert live.viewer_executable() == str(Path(sys.executable).parent / "rerun")


def test_a_viewer_that_exits_at_once_is_a_one_line_error_with_its_reason(monkeypatch,
                                                                          tmp_path):
    fake = tmp_path / "rerun"
    fake.write_text("#!/bin/sh\necho 'starting' >&2\necho 'Error: no display here' >&2\n"
                    "exit 3\n")
    fake.chmod(0o755)
    monkeypatch.setattr(live, "viewer_executable", lambda: str(fake))
    began = time.monotonic()
    with pytest.raises(live.ViewerError) as exc:
        live.spawn_viewer(free_port())
    assert time.monotonic() - began < 5.0
    text = str(exc.value)
    assert "\n" not in text and "exited at once (status 3)" in text
    assert "Error: no display here" in text and "--save FILE.rrd" in text


def test_no_viewer_anywhere_is_named(monkeypatch):
    monkeypatch.setattr(live, "viewer_executable", lambda: None)
    with pytest.raises(live.ViewerError, match="no Rerun viewer to start"):
        live.spawn_viewer(free_port())


def test_connect_to_a_dead_port_fails_before_any_process(tmp_path, capsys):
    """cli.main in this process: the conftest's guard fails the test if a process of the
    run starts."""
    out = tmp_path / "run"
    url = dead_url()
    assert cli.main(["up", RING4, "--out", str(out), "--rerun-connect", url]) == 2
    assert f"swarm up: error: no Rerun viewer at {url}" in capsys.readouterr().err
    assert not out.exists()  # nothing started, nothing written


def test_check_reachable_takes_a_live_url_and_names_a_bad_one():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        url = live.viewer_url(server.getsockname()[1])
        assert live.check_reachable(url, timeout=1.0) == url
    with pytest.raises(live.ViewerError, match="expected a Rerun URL"):
        live.check_reachable("tcp/127.0.0.1:9876")


@pytest.mark.ci  # the supervisor's handling of a live world: the system tier
def test_a_recorder_that_fails_at_its_start_ends_the_run_at_once(tmp_path):
    """The recorder's own check (the supervisor's flags passed it a dead URL, as when a
    viewer goes away between swarm up's check and the recorder's start): it exits at its
    start, and the supervisor stops the world, which would wait for it in its start
    barrier (here 300 s), with a last word that says nothing ran."""
    out = tmp_path / "run"
    url = dead_url()
    began = time.monotonic()
    launch = launcher.up(RING4, (1, 2, 3, 4), out=out, progress=False,
                         overrides={"horizon": 0.3}, rerun=("connect", url),
                         world_flags=["--barrier", "300"])
    took = time.monotonic() - began
    assert took < 120, took  # not the barrier's 300 s
    assert f"no Rerun viewer at {url}" in launch.recorder_failure
    assert launch.recorder_failure.startswith("exit status 2: recorder: error: ")
    assert not launch.ran and launch.cut_short
    assert "so the run was stopped before tick 0: nothing ran" in launch.message
    assert "run cut short" not in launch.message  # the world's SIGTERM is ours: not news


# --- Rerun's flag shapes ---------------------------------------------------------------

def test_the_recorder_takes_the_same_flags():
    from swarm_runtime.tools.foxglove_live import DEFAULT_PORT
    from swarm_runtime.tools.recorder import build_parser
    base = ["--scenario", RING4, "--out", "r.mcap"]
    parse = build_parser().parse_args
    assert parse([*base, "--spawn"]).rerun == ["spawn"]
    assert parse([*base, "--rerun-connect", "rerun+http://h:1/proxy"]).rerun == [
        "connect", "rerun+http://h:1/proxy"]
    assert parse([*base, "--save", "x.rrd"]).rerun == ["save", "x.rrd"]
    assert parse([*base, "--serve"]).rerun == ["serve"]
    assert parse([*base, "--foxglove"]).foxglove == DEFAULT_PORT == cli.parser.FOXGLOVE_PORT
    assert parse([*base, "--foxglove", "9000"]).foxglove == 9000
    # What the supervisor gives it, for each mode.
    for rerun, flags in ((("spawn", None), ["--spawn"]), (("save", "x.rrd"), ["--save", "x.rrd"]),
                         (("connect", "u"), ["--rerun-connect", "u"]),
                         (("serve", "9000"), ["--serve", "9000"])):
        commands = launcher.process_commands(RING4, (1,), "r", 7447, Path("o"), 1.0,
                                             rerun=rerun)
        assert commands["recorder"][-len(flags):] == flags
        assert parse(commands["recorder"][3:]).rerun == [v for v in rerun if v]


def test_parse_rerun_flag_names_the_flag():
    with pytest.raises(ValueError, match=r"^--serve 99999: expected"):
        live.parse_rerun_flag(["serve", "99999"])
    with pytest.raises(ValueError, match=r"^--save x.txt: expected"):
        live.parse_rerun_flag(["save", "x.txt"])
    with pytest.raises(FlagError, match=r"^--rerun watch: expected"):
        live.parse_rerun_flag(["watch"])


# --- a small run of 12 robots: the reports and the replay ------------------------------

@pytest.fixture(scope="module")
def ring12(tmp_path_factory):
    """``swarm up`` of 12 robots on a ring for 0.3 s, with its recording: (stdout, out)."""
    where = tmp_path_factory.mktemp("ring12")
    scenario = where / "ring12.toml"
    made = swarm("scenario", "ring", "--agents", "12", "--out", str(scenario), "--json")
    assert made.returncode == 0, made.stderr
    assert json.loads(made.stdout) == {"name": "ring-12-seed0", "layout": "ring", "agents": 12,
                                       "k": 3, "seed": 0, "out": str(scenario)}
    out = where / "run"
    done = swarm("up", str(scenario), "--horizon", "0.3", "--out", str(out), "--quiet")
    assert done.returncode in (0, 1, 4), done.stderr  # the windows lie past the horizon
    return done.stdout, out


@pytest.fixture(scope="module")
def recorded(golden):
    """A recording to read, replay and analyse: the committed golden one's path."""
    return golden.path


def table_lines(text: str, header: str, row: str = r"(phi_|x\^)\d") -> list[str]:
    """The table of ``text`` whose first line starts with ``header``: it, and its rows
    (the lines that match ``row``, up to the first that does not)."""
    lines = text.splitlines()
    start = next(n for n, line in enumerate(lines) if line.startswith(header))
    rows = [lines[start]]
    for line in lines[start + 1:]:
        if not re.match(row, line):
            break
        rows.append(line)
    return rows


def assert_columns_line_up(lines: list[str], left: list[str], right: list[str]) -> None:
    """Each ``left`` column's cells start where its header does, each ``right`` column's
    cells end where its header does, in every row."""
    header, rows = lines[0], lines[1:]
    assert len(rows) >= 10, lines  # one- and two-digit ids both
    for name in left:
        at = header.index(name)
        for row in rows:
            assert row[at - 2:at] == "  " and row[at] != " ", (name, row)
    for name in right:
        end = header.index(name) + len(name)
        for row in rows:
            assert row[end - 1] != " " and row[end:end + 2] in ("  ", ""), (name, row)


@pytest.mark.ci  # swarm up's own report of a live run of 12: the system tier
def test_the_run_report_lines_up_for_two_digit_ids(ring12):
    stdout, _ = ring12
    tasks = table_lines(stdout, "task ")
    assert any(line.startswith("phi_12 ") for line in tasks)
    assert_columns_line_up(tasks, left=["window", "held"], right=["least robustness"])


@pytest.mark.ci  # a recording of 12 robots, made by the run above
def test_the_analysis_report_lines_up_for_two_digit_ids(ring12):
    _, out = ring12
    done = swarm("analyze", str(out / "recording.mcap"))
    assert done.returncode in (0, 1), done.stderr
    assert_columns_line_up(table_lines(done.stdout, "task "), left=["satisfied"],
                           right=["least robustness"])


def test_the_graph_and_design_tables_line_up(capsys, paper):
    code = cli.main(["graph", PAPER16])
    assert code == 0
    assert_columns_line_up(table_lines(capsys.readouterr().out, "agent", row=r"\s*\d+  "),
                           left=["k-hop neighbours"], right=["agent", "lambda_min(M_i)"])
    cli.main(["design", PAPER16])
    out = capsys.readouterr().out
    assert_columns_line_up(table_lines(out, "task  "), left=["estimates", "funnels"],
                           right=["rho_max", "rho_opt", "rho_hat(0)"])


def test_the_table_helper_pads_to_the_widest_cell():
    from swarm_runtime.cli.report import table
    lines = table(["id", "value", "note"], [["7", "1.5", "a"], ["128", "10.25", ""]], "<><")
    assert lines == ["id   value  note", "7      1.5  a", "128  10.25"]


def test_replay_saves_with_the_recording_after_the_flag(recorded, tmp_path):
    """`swarm replay --save x.rrd rec.mcap`: the flag takes its one value, and the recording
    stays the positional."""
    rrd = tmp_path / "x.rrd"
    done = swarm("replay", "--save", str(rrd), str(recorded), "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["rerun"] == {"mode": "save", "target": str(rrd)} and report["ticks"] > 10
    rerun = Path(sys.executable).parent / "rerun"
    verified = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True,
                              env=dict(os.environ, RERUN_ANALYTICS="false"), timeout=120)
    assert verified.returncode == 0, verified.stderr


def test_replay_to_a_dead_viewer_fails_fast(recorded):
    url = dead_url()
    done = swarm("replay", str(recorded), "--connect", url, timeout=60)
    assert done.returncode == 2 and f"no Rerun viewer at {url}" in done.stderr
    assert "Traceback" not in done.stderr


# --- progress --------------------------------------------------------------------------

def test_progress_into_a_pipe_writes_no_carriage_return(recorded):
    done = swarm("analyze", str(recorded))
    assert done.returncode in (0, 1)
    assert "\r" not in done.stderr and "reading" not in done.stderr


def test_progress_on_a_terminal_has_an_eta_reaches_100_and_names_the_command(recorded,
                                                                               tmp_path):
    import fcntl
    import struct
    import termios
    primary, secondary = pty.openpty()
    # A terminal of 100 columns (a bare pty has none, and tqdm fits its bar to the width).
    fcntl.ioctl(secondary, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    try:
        done = swarm("replay", str(recorded), "--save",
                     str(tmp_path / "y.rrd"), stderr=secondary)
        os.close(secondary)
        secondary = -1
        chunks = []
        while True:
            try:
                data = os.read(primary, 65536)
            except OSError:  # the terminal's other end is closed: all read
                break
            if not data:
                break
            chunks.append(data)
    finally:
        if secondary >= 0:
            os.close(secondary)
        os.close(primary)
    text = b"".join(chunks).decode("utf-8", "replace")
    assert done.returncode == 0, text
    bar = [part for part in re.split(r"[\r\n]", text) if "reading" in part]
    assert bar and all(part.startswith("swarm replay: reading") for part in bar), text
    assert "100%" in bar[-1] and "<" in bar[-1]  # elapsed<remaining: tqdm's ETA
    assert "analyze" not in text


# --- --json on every command that reports ----------------------------------------------

def test_certs_json(tmp_path):
    done = swarm("certs", str(tmp_path / "c"), RING4, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["identities"] == ["world", "recorder", "router", "operator", "agent-1",
                                    "agent-2", "agent-3", "agent-4"]
    for name, folder in report["directories"].items():
        assert (Path(folder) / f"{name}.pem").is_file()


def test_scenario_json_without_out_carries_the_toml():
    done = swarm("scenario", "line", "--agents", "3", "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["out"] is None and report["agents"] == 3
    import tomllib
    assert len(tomllib.loads(report["toml"])["agents"]) == 3


@pytest.mark.ci  # a live run of its own
def test_fault_json_says_from_which_tick(tmp_path):
    out = tmp_path / "run"
    with running_swarm(RING4, out, "--horizon", "3", until_tick=20) as proc:
        where = json.loads((out / "run.json").read_text())
        sent = subprocess.run([SWARM, "fault", "drop", "--run", where["run"], "--runs",
                               str(out), "--source", "1", "--target", "2",
                               "--duration", "0.2", "--json"], capture_output=True, text=True,
                              cwd=ROOT, timeout=60)
        proc.communicate(timeout=120)
    assert sent.returncode == 0, sent.stderr
    report = json.loads(sent.stdout)
    assert report["confirmed"] and report["from_tick"] >= 20 and report["run"] == where["run"]
    assert report["fault"].startswith("drop") and report["record"]["kind"] == "drop"
