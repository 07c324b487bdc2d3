"""Command-line flags that more than one command or process takes, defined once.

The ``swarm`` commands (``cli``) and the processes of a run (``python -m agent``,
``world``, ``tools.recorder``) share the timing overrides and their checks; the connection
flags are in ``transport.add_zenoh_flags``.
"""

from __future__ import annotations

import argparse
import math
import os

from ..core.errors import SwarmError
from ..core.scenarios.scenario import INTEGRATORS


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


MIN_PACE = 1e-3  # a thousand times slower than real time, at the slowest


def pace(text: str) -> float | None:
    """An argparse type for --pace: a number in [MIN_PACE, inf), or "max" (None: as fast
    as it goes; a compose file cannot default a variable to nothing, so it says max)."""
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= MIN_PACE):
        raise argparse.ArgumentTypeError(
            f"expected a number of at least {MIN_PACE:g} (1 is real time) or max (as fast "
            f"as it goes), got {text!r}")
    return value


ENV_PACE = "SWARM_PACE"  # the default of the world's --pace (a compose file passes it on)


def pace_from(text: str | None) -> float | None:
    """The world's --pace value (or $SWARM_PACE's), or None for as fast as it goes."""
    if text is None:
        return None
    try:
        return pace(text)
    except argparse.ArgumentTypeError as exc:
        raise SwarmError(f"--pace (or ${ENV_PACE}): {exc}") from None


TIMING = ("tick", "substep", "horizon", "hold", "integrator")


def add_timing_flags(parser: argparse.ArgumentParser) -> None:
    """Overrides of the scenario's timing, given alike to every process of a run."""
    group = parser.add_argument_group("timing overrides")
    for name, what in (("tick", "lockstep tick"), ("substep", "world integration step"),
                       ("horizon", "horizon")):
        group.add_argument(f"--{name}", type=positive_float, metavar="S",
                           help=f"override the scenario's {what} [s]")
    group.add_argument("--hold", choices=("onboard", "zoh"), help="override the input hold")
    group.add_argument("--integrator", choices=INTEGRATORS,
                       help="override the world's integrator (rkc: for stiff loops)")


# [s] a link silent this long is closed, and the liveliness tokens behind it vanish. Long
# enough that a network outage shorter than the world's input deadline (a cable pulled
# and put back, a router restarted) leaves every session, token and queued message in
# place: TCP delivers what was queued once the link is back, and the lockstep run goes on
# as if nothing happened. A killed process closes its sockets, so it is seen at once
# whatever the lease; a paused one (SIGSTOP) is taken out by the world at the pause's
# tick when the fault schedule pauses it, else by the deadline.
LEASE = 10.0
ENV_LEASE = "SWARM_LEASE"


def lease_from(value: str | float | None) -> float:
    """The lease in seconds from --lease (or $SWARM_LEASE); LEASE if None or empty."""
    if value is None or value == "":
        return LEASE
    try:
        seconds = float(value)
    except ValueError:
        seconds = math.nan
    if not (math.isfinite(seconds) and 0.1 <= seconds <= 3600):
        raise SwarmError(f"--lease (or ${ENV_LEASE}) {value!r}: expected a number of seconds "
                         "from 0.1 to 3600")
    return seconds


def _lease(text: str) -> float:
    try:
        return lease_from(text)
    except SwarmError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_lease_flag(parser) -> None:
    """--lease S: how long a silent link lives (``LEASE``); every process of a run takes
    the same value, most easily from $SWARM_LEASE."""
    parser.add_argument("--lease", type=_lease, default=os.environ.get(ENV_LEASE) or None,
                        metavar="S",
                        help=f"seconds a silent link lives before it is closed (default: "
                             f"${ENV_LEASE}, else {LEASE:g}); a network outage shorter than "
                             "this is ridden through")


ENV_SCHEDULING = "SWARM_SCHEDULING"  # the default of --scheduling, for every process


def add_scheduling_flag(parser: argparse.ArgumentParser) -> None:
    """--scheduling of every process of a run (``transport.share_the_cores``)."""
    parser.add_argument("--scheduling", default=os.environ.get(ENV_SCHEDULING) or "batch",
                        metavar="POLICY",
                        help="the process's CPU scheduling: batch (Linux SCHED_BATCH: a "
                             "woken process does not preempt the running one) or inherit "
                             "(the policy it was started with; default: "
                             f"${ENV_SCHEDULING}, else batch)")


def check_scheduling(policy: str) -> None:
    """A SwarmError unless ``policy`` is one --scheduling takes (``swarm up`` checks
    $SWARM_SCHEDULING with it before it starts the processes that read it)."""
    if policy not in ("batch", "inherit"):
        raise SwarmError(f"--scheduling (or ${ENV_SCHEDULING}): expected batch or inherit, "
                         f"got {policy!r}")


def timing_overrides(args) -> dict:
    """The timing overrides given on the command line, as scenario field -> value."""
    return {k: getattr(args, k) for k in TIMING if getattr(args, k, None) is not None}
