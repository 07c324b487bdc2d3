"""The verdict of a run, typed: what ``sim.verdict`` returns, what the world writes to
``verdict.json`` and what ``swarm sim --json`` and ``swarm up --json`` print.

``Verdict.to_json()`` gives the dict of that file, key for key and in the same order, and
``Verdict.from_json`` reads one back, checking every field: a file that is damaged, or
that is not a verdict, raises ``VerdictError`` naming the field, never a ``KeyError``
somewhere later. Every field, its type and its meaning: docs/runtime.md, "The verdict
(verdict.json)".

A non-finite measurement (a NaN ratio of a run that ended before its first sample, a
robustness of ``true``) is written as ``null`` (``jsonio``): ``from_json`` reads a
``null`` measurement back as NaN, and a ``null`` where the field is optional as None.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from .errors import EXIT_FAILED, EXIT_NOT_CERTIFIED, EXIT_OK, SwarmError
from .scenarios.scenario import OLDER_INTEGRATOR

__all__ = ["VerdictError", "TaskVerdict", "EstimateVerdict", "RunTiming", "DistributedReport",
           "Certificate", "Verdict", "COUNTERS", "DESIGN_STATUSES"]

# What ``Design.status`` says of the design a run ran: every condition holds and none on
# a caveat; every condition holds, some only on a caveat; a condition fails.
DESIGN_STATUSES = ("certified", "caveat", "refused")


class RunStatus(IntEnum):
    """How far a run got (``RunResult.status``, verdict.json's ``status``). Not an exit
    status (``errors.EXIT_*``): this says where the run stopped, the exit status what the
    run showed. 1 is not used."""

    HORIZON = 0         # it ran to the horizon
    SOLVER_STOPPED = 2  # continuous mode: the ODE solver stopped before the horizon
    BLEW_UP = 3         # the world's integrator could not follow the loop, or |p| diverged
    ABORTED = 4         # a distributed run stopped early: a signal, a lost process, a stop


class VerdictError(SwarmError, ValueError):
    """A verdict (verdict.json, a ``--json`` output) that is not the shape of docs/runtime.md.

    Parameters
    ----------
    message : str
        What is wrong, naming the value and what was expected.
    field : str
        Dotted path of the offending field, e.g. ``"tasks[3].satisfied"``.
    """

    def __init__(self, message: str, field: str):
        self.field = field
        super().__init__(f"verdict: {field}: {message}")


# The counters a verdict may hold, and the type each must have when present: the reference
# simulator's (sim.py), then the world's (runtime/world.py). The dict is open (a counter is
# added without a new version); the first four are always there. docs/runtime.md says what
# each counts.
COUNTERS: dict[str, str] = {
    "ticks": "int", "observer_bound_violations": "int", "estimate_bound_violations": "int",
    "funnel_violations": "int", "onboard_funnel_violations": "int", "link_drops": "int",
    "integrator_steps": "int", "integrator_rejected": "int", "integrator_rhs": "int",
    "nfev": "int", "njev": "int",
    "solver_observer_clipped": "int", "solver_funnel_clipped": "int",
    "messages_sent": "int", "messages_received": "int", "rejected": "int", "late": "int",
    "deadline_misses": "int", "extra_tokens": "int", "decisions": "list", "faults_injected": "list",
    "tick0_unix": "number", "cpu_process_s": "number", "cpu_main_thread_s": "number",
    "cpu_physics_s": "number",
    "run_seconds": "number", "timing_s": "object",
    "input_peak": "number", "input_saturated": "int", "input_samples": "int",  # with u_max
}
_ALWAYS_COUNTED = ("ticks", "observer_bound_violations", "estimate_bound_violations",
                   "funnel_violations")


@dataclass(frozen=True)
class TaskVerdict:
    """One task phi_i over its window: its least true robustness, and whether it held."""

    agent: int
    formula: str                      # stl.format_formula of the task the design ran
    added_by_design: bool             # an anchor task psi^Bound (Remark 9)
    narrowed_from: str | None         # the goal as written, when the design narrowed it
    window: tuple[float, float]       # [a, b] of the task's temporal operator [s]
    least_robustness: float | None    # None while the window has not been reached
    satisfied: bool
    evaluated: bool                   # the run reached the window

    def to_json(self) -> dict:
        return {"agent": self.agent, "formula": self.formula,
                "added_by_design": self.added_by_design, "narrowed_from": self.narrowed_from,
                "window": list(self.window), "least_robustness": self.least_robustness,
                "satisfied": self.satisfied, "evaluated": self.evaluated}

    @classmethod
    def from_json(cls, data: Any, where: str = "task") -> TaskVerdict:
        r = _Fields(data, where, ("agent", "formula", "added_by_design", "narrowed_from",
                                  "window", "least_robustness", "satisfied", "evaluated"))
        return cls(agent=r.integer("agent"), formula=r.text("formula"),
                   added_by_design=r.flag("added_by_design"),
                   narrowed_from=r.optional_str("narrowed_from"), window=r.pair("window"),
                   least_robustness=r.optional_number("least_robustness"),
                   satisfied=r.flag("satisfied"), evaluated=r.flag("evaluated"))


@dataclass(frozen=True)
class EstimateVerdict:
    """One estimate x^j_target that a task reads: the worst of its bounds over the run."""

    estimator: int                    # j, the agent that holds the estimate
    target: int
    used_by: tuple[int, ...]          # the agents whose tasks read it
    max_error_over_delta: float       # max over the run of |x~| / delta (held below 1)
    max_xi_over_rho: float            # max over the run of |xi| / rho, eq. (10)
    held: bool                        # max_error_over_delta < 1

    def to_json(self) -> dict:
        return {"estimator": self.estimator, "target": self.target,
                "used_by": list(self.used_by), "max_error_over_delta": self.max_error_over_delta,
                "max_xi_over_rho": self.max_xi_over_rho, "held": self.held}

    @classmethod
    def from_json(cls, data: Any, where: str = "estimate") -> EstimateVerdict:
        r = _Fields(data, where, ("estimator", "target", "used_by", "max_error_over_delta",
                                  "max_xi_over_rho", "held"))
        return cls(estimator=r.integer("estimator"), target=r.integer("target"),
                   used_by=r.integers("used_by"),
                   max_error_over_delta=r.measure("max_error_over_delta"),
                   max_xi_over_rho=r.measure("max_xi_over_rho"), held=r.flag("held"))


@dataclass(frozen=True)
class RunTiming:
    """The timing that ran (the design may have lowered the scenario's tick)."""

    tick: float                       # lockstep tick [s]
    substep: float                    # the world's integration step inside a tick [s]
    hold: str                         # "onboard" or "zoh"
    integrator: str = OLDER_INTEGRATOR  # the world's: "dopri5" or "rkc"

    def to_json(self) -> dict:
        return {"tick": self.tick, "substep": self.substep, "hold": self.hold,
                "integrator": self.integrator}

    @classmethod
    def from_json(cls, data: Any, where: str = "timing") -> RunTiming:
        r = _Fields(data, where, ("tick", "substep", "hold"), optional=("integrator",))
        return cls(tick=r.number("tick"), substep=r.number("substep"), hold=r.text("hold"),
                   integrator=r.text("integrator") if "integrator" in r.data
                   else OLDER_INTEGRATOR)


@dataclass(frozen=True)
class DistributedReport:
    """What only a distributed run (``swarm up``) has: why it stopped and what each agent
    reported at the Stop. The dicts are keyed by agent id (strings in the JSON)."""

    stop_reason: str                               # "horizon" when it ran to its end
    received_by: dict[int, dict[int, int]]         # agent -> sender -> messages it used
    agents_rejected: dict[int, int]                # agent -> messages it rejected
    agent_timing_s: dict[int, dict[str, float]]    # agent -> phase -> seconds (AgentReport)

    def to_json(self) -> dict:
        """The four keys as verdict.json holds them (after the Verdict's own)."""
        return {"stop_reason": self.stop_reason,
                "received_by": {str(a): {str(s): n for s, n in heard.items()}
                                for a, heard in self.received_by.items()},
                "agents_rejected": {str(a): n for a, n in self.agents_rejected.items()},
                "agent_timing_s": {str(a): dict(t) for a, t in self.agent_timing_s.items()}}

    @classmethod
    def from_json(cls, data: dict) -> DistributedReport:
        """From the verdict's own dict (these keys sit beside the others)."""
        r = _Fields(data, "", None)
        heard = _by_agent(r.mapping("received_by"), "received_by")
        rejected = _by_agent(r.mapping("agents_rejected"), "agents_rejected")
        timing = _by_agent(r.mapping("agent_timing_s"), "agent_timing_s")
        return cls(
            stop_reason=r.text("stop_reason"),
            received_by={a: {s: _int(n, f"received_by.{a}.{s}")
                             for s, n in _by_agent(h, f"received_by.{a}").items()}
                         for a, h in heard.items()},
            agents_rejected={a: _int(n, f"agents_rejected.{a}") for a, n in rejected.items()},
            agent_timing_s={a: {phase: _number(x, f"agent_timing_s.{a}.{phase}")
                                for phase, x in _object(t, f"agent_timing_s.{a}").items()}
                            for a, t in timing.items()})


_DISTRIBUTED = ("stop_reason", "received_by", "agents_rejected", "agent_timing_s")


@dataclass(frozen=True)
class Certificate:
    """The premise of the design's certificates that a run can break: the top robot speed
    that the tick certificate and Step C's disks assume. The world measures every robot's
    speed at every right-hand side of its integrator (|p_i'|, and |x_ic'| of its other
    components but an omni robot's heading); the certificate is void from the first time
    a robot goes faster than the speed assumed for it. Fields are None where the run did
    not measure (a verdict of an older version has no certificate at all)."""

    speed_assumed: float | None              # Design.speed [m/s]
    peak_speed: float | None = None          # the fastest robot's peak [m/s]
    peak_robot: int | None = None
    peak_time_s: float | None = None
    void_from_s: float | None = None         # None: the premise held over the whole run
    void_robot: int | None = None            # the robot that broke it first
    void_speed: float | None = None          # its speed then [m/s]
    void_speed_assumed: float | None = None  # the speed assumed for it [m/s]
    _FIELDS = ("premises_kept", "speed_assumed", "peak_speed", "peak_robot", "peak_time_s",
               "void_from_s", "void_robot", "void_speed", "void_speed_assumed")

    @property
    def kept(self) -> bool:
        """No robot went faster than the certificate assumes for it."""
        return self.void_from_s is None

    def describe(self) -> str:
        """"void from t = ... s (...)", or the run's top speed against the assumed one."""
        if not self.kept:
            return (f"void from t = {self.void_from_s:.4g} s (robot {self.void_robot} at "
                    f"{_or_nan(self.void_speed):.4g} m/s, above the assumed "
                    f"{_or_nan(self.void_speed_assumed):.4g} m/s; the run's top: robot "
                    f"{self.peak_robot} at {_or_nan(self.peak_speed):.4g} m/s, t = "
                    f"{_or_nan(self.peak_time_s):.4g} s)")
        if self.peak_speed is None or self.peak_time_s is None:
            return "its speed premise was not measured"
        return (f"its speed premise held: top speed {self.peak_speed:.3g} m/s (robot "
                f"{self.peak_robot} at t = {self.peak_time_s:.4g} s), at most "
                f"{_or_nan(self.speed_assumed):.3g} m/s assumed")

    def to_json(self) -> dict:
        return {"premises_kept": self.kept, "speed_assumed": self.speed_assumed,
                "peak_speed": self.peak_speed, "peak_robot": self.peak_robot,
                "peak_time_s": self.peak_time_s, "void_from_s": self.void_from_s,
                "void_robot": self.void_robot, "void_speed": self.void_speed,
                "void_speed_assumed": self.void_speed_assumed}

    @classmethod
    def from_json(cls, data: Any, where: str = "certificate") -> Certificate:
        r = _Fields(data, where, cls._FIELDS)
        robot = {name: None if r.get(name) is None else r.integer(name)
                 for name in ("peak_robot", "void_robot")}
        c = cls(speed_assumed=r.optional_number("speed_assumed"),
                peak_speed=r.optional_number("peak_speed"), peak_robot=robot["peak_robot"],
                peak_time_s=r.optional_number("peak_time_s"),
                void_from_s=r.optional_number("void_from_s"), void_robot=robot["void_robot"],
                void_speed=r.optional_number("void_speed"),
                void_speed_assumed=r.optional_number("void_speed_assumed"))
        if r.flag("premises_kept") != c.kept:
            raise VerdictError("must be false exactly when void_from_s is a time",
                               r.path("premises_kept"))
        return c


def _or_nan(x: float | None) -> float:
    return math.nan if x is None else x


# Fields that verdicts of older versions lack (they are read as unknown, not as false).
_NEWER = ("run_held", "design_status", "certificate")


@dataclass(frozen=True)
class Verdict:
    """The verdict of one run: every task, every estimate a task reads, and the counters.

    ``to_json()`` is verdict.json (and the ``--json`` output of ``swarm sim`` and ``swarm
    up``); docs/runtime.md, "The verdict (verdict.json)", gives every field, its type and
    its meaning.
    ``counters`` is open-ended; ``COUNTERS`` lists the known ones.
    """

    mode: str                          # "lockstep", "continuous" or "distributed"
    scenario: str                      # the scenario's name
    ok: bool                           # every task, bound and funnel held, RunStatus.HORIZON
    max_speed: float | None            # fastest robot [m/s]; None if not finite
    speed_assumed: float | None        # the speed the tick certificate assumes [m/s]
    timing: RunTiming
    tasks: tuple[TaskVerdict, ...]
    estimates: tuple[EstimateVerdict, ...]
    all_pairs_max_error_over_delta: float   # over every (estimator, target) pair
    all_pairs_max_xi_over_rho: float
    task_e_range: tuple[float, float]       # least and largest e_i over the run, in (-1, 0)
    counters: dict[str, Any]
    wall_time_s: float
    status: int                        # a RunStatus (an int in an older or newer verdict)
    message: str                       # why, when status is not HORIZON ("" otherwise)
    design_ok: bool                    # every condition of the design held (caveats too)
    distributed: DistributedReport | None = None  # a distributed run's extras
    design_status: str | None = None   # DESIGN_STATUSES; None in an older verdict
    certificate: Certificate | None = None  # its premise as the run kept it; None: older
    _FIELDS = ("mode", "scenario", "ok", "max_speed", "speed_assumed", "timing", "tasks",
               "estimates", "all_pairs_max_error_over_delta", "all_pairs_max_xi_over_rho",
               "task_e_range", "counters", "wall_time_s", "status", "message", "design_ok")

    @property
    def certified(self) -> bool:
        """The design is certified and the run kept every premise of its certificate (an
        older verdict, which knows neither: its design's conditions held)."""
        if self.design_status is None:
            return self.design_ok
        return self.design_status == "certified" and (self.certificate is None
                                                      or self.certificate.kept)

    @property
    def exit_status(self) -> int:
        """EXIT_FAILED when a task or bound failed; else EXIT_OK on a certified design
        whose premises the run kept, EXIT_NOT_CERTIFIED otherwise (it held, but nothing
        certifies it). A run cut short is its caller's to say (EXIT_CUT_SHORT)."""
        if not self.ok:
            return EXIT_FAILED
        return EXIT_OK if self.certified else EXIT_NOT_CERTIFIED

    @property
    def held(self) -> bool:
        """The run held on a certified design, every premise kept: what exit status 0 says."""
        return self.exit_status == EXIT_OK

    @property
    def ticks(self) -> int:
        """The ticks run (samples 0..ticks)."""
        return int(self.counters["ticks"])

    @property
    def stop_reason(self) -> str | None:
        """Why a distributed run stopped ("horizon" at its end); None for the reference."""
        return self.distributed.stop_reason if self.distributed is not None else None

    def to_json(self) -> dict:
        """The verdict as a dict of JSON values (before ``jsonio.dumps``): verdict.json."""
        out = {"mode": self.mode, "scenario": self.scenario, "ok": self.ok,
               "max_speed": self.max_speed, "speed_assumed": self.speed_assumed,
               "timing": self.timing.to_json(), "tasks": [t.to_json() for t in self.tasks],
               "estimates": [e.to_json() for e in self.estimates],
               "all_pairs_max_error_over_delta": self.all_pairs_max_error_over_delta,
               "all_pairs_max_xi_over_rho": self.all_pairs_max_xi_over_rho,
               "task_e_range": list(self.task_e_range),
               "counters": copy.deepcopy(self.counters), "wall_time_s": self.wall_time_s,
               "status": self.status, "message": self.message, "design_ok": self.design_ok,
               "run_held": self.ok, "design_status": self.design_status,
               "certificate": self.certificate.to_json() if self.certificate else None}
        if self.distributed is not None:
            out.update(self.distributed.to_json())
        return out

    @classmethod
    def from_json(cls, data: Any) -> Verdict:
        """A verdict from its JSON (``json.loads`` of verdict.json); ``VerdictError``
        names the first field that is missing, unknown or of the wrong type."""
        distributed = isinstance(data, dict) and any(k in data for k in _DISTRIBUTED)
        r = _Fields(data, "", cls._FIELDS + (_DISTRIBUTED if distributed else ()),
                    optional=_NEWER)
        if "run_held" in r.data and r.flag("run_held") != r.flag("ok"):
            raise VerdictError("must be the same as ok (the run's outcome)", "run_held")
        status = r.data.get("design_status")
        if status is not None and status not in DESIGN_STATUSES:
            raise VerdictError(f"expected one of {', '.join(DESIGN_STATUSES)}, got "
                               f"{_kind(status)} {status!r}", "design_status")
        certificate = r.data.get("certificate")
        tasks = r.sequence("tasks")
        estimates = r.sequence("estimates")
        return cls(mode=r.text("mode"), scenario=r.text("scenario"), ok=r.flag("ok"),
                   max_speed=r.optional_number("max_speed"),
                   speed_assumed=r.optional_number("speed_assumed"),
                   timing=RunTiming.from_json(r.get("timing"), "timing"),
                   tasks=tuple(TaskVerdict.from_json(t, f"tasks[{i}]")
                               for i, t in enumerate(tasks)),
                   estimates=tuple(EstimateVerdict.from_json(e, f"estimates[{i}]")
                                   for i, e in enumerate(estimates)),
                   all_pairs_max_error_over_delta=r.measure("all_pairs_max_error_over_delta"),
                   all_pairs_max_xi_over_rho=r.measure("all_pairs_max_xi_over_rho"),
                   task_e_range=r.pair("task_e_range", measured=True),
                   counters=_counters(r.mapping("counters")),
                   wall_time_s=r.number("wall_time_s"), status=r.integer("status"),
                   message=r.text("message"), design_ok=r.flag("design_ok"),
                   distributed=DistributedReport.from_json(data) if distributed else None,
                   design_status=status,
                   certificate=None if certificate is None
                   else Certificate.from_json(certificate))


# --- reading -------------------------------------------------------------------------

def _kind(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _int(value: Any, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise VerdictError(f"expected an integer, got {_kind(value)} {value!r}", where)
    return value


def _number(value: Any, where: str) -> float:
    if not _is_number(value):
        raise VerdictError(f"expected a number, got {_kind(value)} {value!r}", where)
    return value


def _object(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise VerdictError(f"expected an object, got {_kind(value)}", where)
    return value


def _by_agent(value: Any, where: str) -> dict[int, Any]:
    """An object keyed by agent ids ("3"), with the keys as ints, in the file's order."""
    out = {}
    for key, item in _object(value, where).items():
        if not (isinstance(key, str) and key.isdigit()):
            raise VerdictError(f"expected agent ids as keys, got {key!r}", where)
        out[int(key)] = item
    return out


def _counters(value: dict) -> dict[str, Any]:
    for name in _ALWAYS_COUNTED:
        if name not in value:
            raise VerdictError("missing", f"counters.{name}")
    check = {"int": _int, "number": _number, "object": _object}
    for name, kind in COUNTERS.items():
        if name not in value:
            continue
        if kind == "list":
            if not isinstance(value[name], list):
                raise VerdictError(f"expected a list, got {_kind(value[name])}",
                                   f"counters.{name}")
        else:
            check[kind](value[name], f"counters.{name}")
    return value


class _Fields:
    """The fields of one JSON object, read by name with the path of each in its errors;
    ``names``: every field it must hold and no other (None: do not check the set) but
    the ``optional`` ones (fields that verdicts of older versions lack)."""

    def __init__(self, data: Any, where: str, names: tuple[str, ...] | None,
                 optional: tuple[str, ...] = ()):
        self.where = where
        self.data = _object(data, where or "the verdict")
        if names is not None:
            missing = [n for n in names if n not in self.data]
            if missing:
                raise VerdictError("missing", self.path(missing[0]))
            unknown = sorted(set(self.data) - set(names) - set(optional))
            if unknown:
                raise VerdictError(f"not a field of the verdict (docs/runtime.md); the fields "
                                   f"here are {', '.join(names + optional)}",
                                   self.path(unknown[0]))

    def path(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def get(self, name: str) -> Any:
        if name not in self.data:
            raise VerdictError("missing", self.path(name))
        return self.data[name]

    def integer(self, name: str) -> int:
        return _int(self.get(name), self.path(name))

    def number(self, name: str) -> float:
        return _number(self.get(name), self.path(name))

    def measure(self, name: str) -> float:
        """A measured number; null (a non-finite one, as jsonio writes it) reads as NaN."""
        value = self.get(name)
        return math.nan if value is None else _number(value, self.path(name))

    def optional_number(self, name: str) -> float | None:
        value = self.get(name)
        return None if value is None else _number(value, self.path(name))

    def flag(self, name: str) -> bool:
        value = self.get(name)
        if not isinstance(value, bool):
            raise VerdictError(f"expected true or false, got {_kind(value)} {value!r}",
                               self.path(name))
        return value

    def text(self, name: str) -> str:
        value = self.get(name)
        if not isinstance(value, str):
            raise VerdictError(f"expected a string, got {_kind(value)} {value!r}", self.path(name))
        return value

    def optional_str(self, name: str) -> str | None:
        return None if self.get(name) is None else self.text(name)

    def mapping(self, name: str) -> dict:
        return _object(self.get(name), self.path(name))

    def sequence(self, name: str) -> list:
        value = self.get(name)
        if not isinstance(value, list):
            raise VerdictError(f"expected a list, got {_kind(value)}", self.path(name))
        return value

    def integers(self, name: str) -> tuple[int, ...]:
        return tuple(_int(x, f"{self.path(name)}[{i}]") for i, x in enumerate(self.sequence(name)))

    def pair(self, name: str, measured: bool = False) -> tuple[float, float]:
        value = self.sequence(name)
        if len(value) != 2:
            raise VerdictError(f"expected two numbers, got {len(value)} values", self.path(name))
        read = [math.nan if measured and x is None else _number(x, f"{self.path(name)}[{i}]")
                for i, x in enumerate(value)]
        return read[0], read[1]

