"""What a run of the world leaves on disk: its verdict (the reference's, with the
distributed run's counters and the agents' reports) in verdict.json and its arrays in
result.npz, and the space for both, kept from before tick 0 so that a disk that fills
during the run cannot cost the verdict."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core import jsonio, sim
from ..core.errors import SwarmError
from ..core.verdict import DistributedReport
from .files import RESERVED_SUFFIX, Reservation, oserror_text, write_atomic


def distributed_verdict(design, result, reason: str, counters: dict, timing: dict,
                        reports: dict):
    """The verdict of a distributed run: the reference simulator's verdict of its result
    (``sim.verdict``), with the world's counters and timing, why it stopped, and each
    agent's last report (``protocol.AgentReport``, by agent id)."""
    reference = sim.verdict(result, design)
    return replace(
        reference, mode="distributed",
        counters={**reference.counters, **counters, "timing_s": timing},
        distributed=DistributedReport(
            stop_reason=reason,
            received_by={a: dict(sorted(r.received.items())) for a, r in sorted(reports.items())},
            agents_rejected={a: r.rejected for a, r in sorted(reports.items())},
            agent_timing_s={a: r.timing for a, r in sorted(reports.items())}))


RESERVE_NAME = ".results" + RESERVED_SUFFIX  # the space kept for verdict.json and result.npz


def results_size(d) -> int:
    """An upper bound on the bytes of verdict.json and result.npz of a run of design ``d``:
    the arrays of ``write_results`` (float64, K+1 samples of N agents, P estimates, state
    width n, T tasks), and for the verdict and the archive's headers a margin that grows with
    the agents and estimates (tests/system/test_chaos.py measures both against real runs)."""
    s = d.scenario
    K = int(round(s.horizon / s.tick))
    N, P, T = len(s.agents), len(d.bounds), len(d.tasks)
    n = max(a.n for a in s.agents)
    floats = (K + 1) * (1 + N * n + 2 * P * n + 3 * T) + K * N * n + 2 * P + N
    return 8 * floats + 64 * 1024 + 2048 * (N + P)


def reserve_results(d, out: str) -> Reservation:
    """The space for the results, taken before tick 0 (``results_size``), or a SwarmError
    that names the directory, what is needed and what is free."""
    from .files import free_bytes
    size = results_size(d)
    where = Path(out)
    try:
        where.mkdir(parents=True, exist_ok=True)
        return Reservation(where / RESERVE_NAME, size)
    except OSError as exc:
        free = ""
        try:
            free = f", {free_bytes(where) / 1e6:.2f} MB free"
        except OSError:
            pass
        raise SwarmError(f"--out {out}: cannot keep {size / 1e6:.2f} MB for the run's verdict "
                         f"and arrays ({oserror_text(exc)}{free})") from None


def write_results(out: Path, verdict, result, log) -> bool:
    """verdict.json, then result.npz, each whole or not at all (files.write_atomic);
    False, with a line that names the file, the error and what was kept, when the
    disk refuses one (full, read-only, failing), said through ``log``."""
    arrays = dict(times=result.times, X=result.X, X_hat=result.X_hat, xi=result.xi,
                  U=result.U, rho_true=result.rho_true, rho_hat=result.rho_hat,
                  e_task=result.e_task, pairs=np.array(result.pairs),
                  ids=np.array(result.ids))
    written: list[str] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "verdict.json",
                     lambda f: f.write(jsonio.dumps(verdict.to_json()).encode()))
        written.append("verdict.json")
        write_atomic(out / "result.npz", lambda f: np.savez(f, **arrays))
    except OSError as exc:
        kept = f"{written[0]} was written" if written else "neither verdict.json nor " \
            "result.npz was written"
        log(f"could not write the run's results in {out}: {oserror_text(exc)}; "
            f"{kept} (a recording, if any, is readable up to where it ends)")
        return False
    return True


