"""The ``swarm`` command as a user runs it: output, JSON, exit status, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarm_runtime import cli

PAPER16 = "scenarios/paper16.toml"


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
    assert code == 0
    d = json.loads(out)
    assert d["ok"] is True
    assert len(d["observer"]) == 90 and len(d["tasks"]) == 16
    assert all(c["ok"] for c in d["checks"])
    assert all(r >= 1.0 for r in d["admissible_ratio"].values())  # Proposition 1
    code, out, _ = run(capsys, "design", PAPER16)
    assert code == 0 and "verdict: every condition holds" in out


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
    assert code == 0
    v = json.loads(out)
    assert v["ok"] and v["mode"] == "continuous"
    assert len(v["tasks"]) == 16 and all(t["satisfied"] for t in v["tasks"])
    assert all(e["max_error_over_delta"] < 1 for e in v["estimates"])


def test_sim_fails_when_the_window_is_never_reached(capsys):
    code, out, _ = run(capsys, "sim", PAPER16, "--horizon", "0.5")
    assert code == 1
    assert "verdict: FAILED" in out


def test_bad_inputs_are_named(capsys, tmp_path):
    code, _, err = run(capsys, "graph", str(tmp_path / "missing.toml"))
    assert code == 2 and "cannot read scenario file" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(PAPER16).read_text().replace("tick = 0.005", "tick = \"fast\""))
    code, _, err = run(capsys, "design", str(bad))
    assert code == 2 and "tick" in err and "expected a number" in err
    code, _, err = run(capsys, "sim", PAPER16, "--substep", "0.5")
    assert code == 2 and "substep" in err and "command-line override" in err


def test_bad_flag_value_exits_2():
    proc = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "sim", PAPER16,
                           "--tick", "-1"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "--tick" in proc.stderr and "expected a positive number" in proc.stderr
