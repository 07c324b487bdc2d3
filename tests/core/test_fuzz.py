"""Scenario files mutated as text, not only as values: the loader and the design either
accept them or refuse them with a SwarmError that names what is wrong. Never anything
else (no traceback). 500 cases here, 10,000 in the slow tier."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_runtime.core import design as designs
from swarm_runtime.core.scenarios import generate, scenario
from swarm_runtime.core.errors import SwarmError

ROOT = Path(__file__).resolve().parents[2]

# Small scenarios (a design takes 0.05-0.1 s), with a linear predicate, an F G window and a
# ">=" pair distance added, so that every part of the grammar and of the file is hit.
EXTRA_TASK = '''
[[tasks]]
agent = 3
formula = "F[2, 3] G[0, 1](0.5 * x3[0] - x3[1] + 1 >= 0 & |p3 - p1|^2 >= 0.5)"
'''
BASES = [generate.random_scenario(4, seed=0, tasks="paper").encode() + EXTRA_TASK.encode(),
         generate.random_scenario(4, seed=7, tasks="goals").encode()]

# What a hostile or careless edit puts into a file: extreme and non-finite numbers,
# syntax of TOML and of the formula language, bytes that are not UTF-8.
PIECES = [b"0", b"-1", b"1e308", b"-1e308", b"nan", b"inf", b"1e-320", b"99999999999999999999",
          b"0.0", b"3.5", b'"', b"[", b"]", b"{", b"}", b"=", b"\n", b"#", b",", b".", b"|",
          b"^", b"<=", b">=", b"&", b"!", b"G", b"F", b"[0, 0]", b"p1", b"p9", b"x1[5]",
          b"true", b"\xff", b"\x00", "\u00e9".encode(), b"[[tasks]]", b"agent = 1",
          b"k = ", b"tick = ", b"substep = 1e-9", b"horizon = 1e9", b"[[agents]]\nid = 9\n",
          b'model = "diff"', b"edges = []", b"components = 0"]

edit = st.tuples(st.sampled_from(["insert", "delete", "replace"]), st.floats(0.0, 1.0),
                 st.one_of(st.sampled_from(PIECES), st.binary(max_size=4)),
                 st.integers(1, 12))


def mutate(base: bytes, edits) -> bytes:
    data = bytearray(base)
    for op, where, piece, span in edits:
        at = int(where * len(data))
        if op == "insert":
            data[at:at] = piece
        elif op == "delete":
            del data[at: at + span]
        else:
            data[at: at + len(piece)] = piece
    return bytes(data)


def load_and_design(data: bytes) -> str:
    """'designed', 'refused' (a SwarmError) or 'rejected' (the loader's SwarmError)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mutated.toml"
        path.write_bytes(data)
        try:
            s = scenario.load(path)
        except SwarmError:
            return "rejected"
    try:
        designs.design(s)
    except SwarmError:
        return "refused"
    return "designed"


def fuzz(examples: int):
    seen = {"rejected": 0, "refused": 0, "designed": 0}

    @settings(max_examples=examples, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])
    @given(base=st.sampled_from(BASES), edits=st.lists(edit, min_size=1, max_size=4))
    def case(base, edits):
        seen[load_and_design(mutate(base, edits))] += 1

    case()
    return seen


def test_the_bases_themselves_design():
    assert [load_and_design(b) for b in BASES] == ["designed", "designed"]


def test_mutated_scenario_files_never_raise_anything_but_a_swarm_error():
    seen = fuzz(int(os.environ.get("SWARM_FUZZ_EXAMPLES", 500)))
    # Not only rejected at the parser: some mutations load and reach the design.
    assert seen["rejected"] > 0 and seen["refused"] + seen["designed"] > 0, seen


@pytest.mark.slow
def test_ten_thousand_mutated_scenario_files():
    seen = fuzz(10_000)
    assert sum(seen.values()) >= 10_000 and seen["designed"] > 0, seen
