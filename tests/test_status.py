"""Finding a run by its id (run.json): ``swarm fault --run ID`` with no port given."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest


from swarm_runtime import cli
from swarm_runtime.cli.run_file import locate, read_run_file
from swarm_runtime.core.errors import SwarmError
from swarm_runtime.runtime import transport

DEFAULT = "tcp/127.0.0.1:7447"


def _run_json(folder: Path, run: str, endpoint: str, secure: str | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "run.json"
    path.write_text(json.dumps({"run": run, "endpoint": endpoint, "secure": secure}))
    return path


# --- finding a run ---------------------------------------------------------------------

def test_a_run_is_found_by_its_id_in_the_runs_folder_and_connect_still_wins(tmp_path):
    path = _run_json(tmp_path / "run-1", "run-1", "tcp/127.0.0.1:40001")
    found = locate("run-1", tmp_path, None, None, DEFAULT)
    assert (found.endpoint, found.run_file, found.known) == ("tcp/127.0.0.1:40001", path, True)
    given = locate("run-1", tmp_path, "tcp/10.0.0.2:7447", None, DEFAULT)
    assert given.endpoint == "tcp/10.0.0.2:7447" and given.run_file == path


def test_a_folder_given_to_swarm_up_out_is_found_too_but_only_for_its_own_run(tmp_path):
    path = _run_json(tmp_path, "run-2", "tcp/127.0.0.1:40002")
    assert locate("run-2", tmp_path, None, None, DEFAULT).run_file == path
    other = locate("run-3", tmp_path, None, None, DEFAULT)
    assert (other.run_file, other.endpoint, other.known) == (None, DEFAULT, False)
    assert other.searched == (tmp_path / "run-3" / "run.json", tmp_path / "run.json")


def test_a_secure_run_file_gives_its_certificates_unless_secure_is_given(tmp_path):
    _run_json(tmp_path / "s", "s", "tls/127.0.0.1:40003", secure="/certs/of/the/run")
    assert locate("s", tmp_path, None, None, DEFAULT).secure == "/certs/of/the/run"
    assert locate("s", tmp_path, None, "mine", DEFAULT).secure == "mine"


def test_a_run_file_that_is_not_what_swarm_up_writes_is_an_error_naming_it(tmp_path):
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "run.json").write_text('{"run": "bad", "endpoint": 7447}')
    with pytest.raises(SwarmError, match=r"bad/run.json: expected \{\"run\""):
        read_run_file(tmp_path / "bad" / "run.json", "bad")
    (tmp_path / "bad" / "run.json").write_text("{")
    with pytest.raises(SwarmError, match="not JSON"):
        read_run_file(tmp_path / "bad" / "run.json", "bad")


@pytest.fixture
def nobody_on_the_default_port(monkeypatch):
    """The embedded default moved to a port nobody listens on, whatever else runs here."""
    monkeypatch.setattr(transport, "DEFAULT_PORT", transport.free_port())


@pytest.mark.parametrize("command", [["fault", "drop", "--source", "5", "--target", "9",
                                      "--duration", "1"]])
def test_an_unknown_run_id_names_the_folders_searched_and_exits_2(
        command, tmp_path, capsys, nobody_on_the_default_port):
    started = time.monotonic()
    code = cli.main([*command, "--run", "run-nosuch", "--runs", str(tmp_path), "--wait", "1"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"unknown run 'run-nosuch': no {tmp_path}/run-nosuch/run.json or {tmp_path}/run.json" \
        in err and "Traceback" not in err
    assert time.monotonic() - started < 5  # nothing listens: no session waits for a world
