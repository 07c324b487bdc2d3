"""The analysis of a recording, typed: what ``analyze.analyze`` returns, what
``swarm analyze --json`` prints and what it writes to ``analysis.json``.

The analysis replays the recorded true states and estimates against the design's
bounds: whether each task held over its window, whether each observer bound held, what
each link delivered, and what each fault broke. ``Analysis.to_json()`` gives the dict of
analysis.json, key for key. A non-finite measurement (a ratio with nothing recorded) is
NaN here and ``null`` in the file (``jsonio``). docs/recordings.md lists the fields.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskAnalysis:
    """One task, its robustness recomputed from the recorded true states."""

    agent: int
    formula: str                       # stl.format_formula of the task the design ran
    added_by_design: bool              # an anchor task psi^Bound (Remark 9)
    narrowed_from: str | None          # the goal as written, when the design narrowed it
    window: tuple[float, float]        # [a, b] of the task's temporal operator
    window_recorded: bool              # the recording reaches the window's end
    least_robustness: float            # least true robustness over the window's ticks; NaN if none
    satisfied: bool                    # window recorded and least_robustness > 0

    def to_json(self) -> dict:
        return {"agent": self.agent, "formula": self.formula,
                "added_by_design": self.added_by_design, "narrowed_from": self.narrowed_from,
                "window": list(self.window), "window_recorded": self.window_recorded,
                "least_robustness": self.least_robustness, "satisfied": self.satisfied}


@dataclass(frozen=True)
class EstimateAnalysis:
    """One estimate x^j_target against its bounds: |x~| < delta (eq. (12)), |xi| < rho (13)."""

    estimator: int
    target: int
    used_by: tuple[int, ...]           # the agents whose tasks read it
    max_error_over_delta: float        # max over the recorded ticks of |x~| / delta
    first_break_s: float | None        # first time |x~| / delta >= 1 (None: it held)
    max_xi_over_rho: float             # max over the recorded ticks of |xi| / rho
    first_xi_break_s: float | None     # first time |xi| / rho >= 1 (None: it held)

    @property
    def held(self) -> bool:
        return self.first_break_s is None and self.first_xi_break_s is None

    def to_json(self) -> dict:
        return {"estimator": self.estimator, "target": self.target,
                "used_by": list(self.used_by),
                "max_error_over_delta": self.max_error_over_delta,
                "first_break_s": self.first_break_s, "max_xi_over_rho": self.max_xi_over_rho,
                "first_xi_break_s": self.first_xi_break_s}


@dataclass(frozen=True)
class LinkAnalysis:
    """One directed communication link, sender -> receiver, over the recorded ticks."""

    sender: int
    receiver: int
    messages: int                      # ticks at which the sender's message was recorded
    gaps: int                          # recorded ticks without it
    held_ticks: int                    # ticks at which the receiver used a held message
    largest_data_age_ticks: int        # the oldest data the receiver ran on

    def to_json(self) -> dict:
        return {"from": self.sender, "to": self.receiver, "messages": self.messages,
                "gaps": self.gaps, "held_ticks": self.held_ticks,
                "largest_data_age_ticks": self.largest_data_age_ticks}


@dataclass(frozen=True)
class BrokenBound:
    """An estimate whose |x~| < delta broke while a fault lasted or after it."""

    estimate: str                      # "x^j_target"
    used_by: tuple[int, ...]
    first_s: float
    last_s: float
    recovered: bool                    # held again before the recording ends
    max_error_over_delta: float

    def to_json(self) -> dict:
        return {"estimate": self.estimate, "used_by": list(self.used_by),
                "first_s": self.first_s, "last_s": self.last_s, "recovered": self.recovered,
                "max_error_over_delta": self.max_error_over_delta}


@dataclass(frozen=True)
class FaultAnalysis:
    """One fault of the run: what broke while it lasted or after, and what recovered."""

    fault: str                         # the fault as the world logged it
    start_s: float
    heal_s: float | None               # None: the recording ends before the heal
    broken_bounds: tuple[BrokenBound, ...]
    tasks_broken: tuple[int, ...]      # tasks whose recorded window was not satisfied
    recovered: bool                    # every broken bound held again
    note: str = ""

    def to_json(self) -> dict:
        out = {"fault": self.fault, "start_s": self.start_s, "heal_s": self.heal_s,
               "broken_bounds": [b.to_json() for b in self.broken_bounds],
               "tasks_broken": list(self.tasks_broken), "recovered": self.recovered}
        return out | ({"note": self.note} if self.note else {})


@dataclass(frozen=True)
class Decision:
    """A decision the run recorded (a stop before the horizon)."""

    decision: str
    reason: str

    def to_json(self) -> dict:
        return {"decision": self.decision, "reason": self.reason}


@dataclass(frozen=True)
class Analysis:
    """The analysis of one recording."""

    recording: str                     # the file analysed
    scenario: str                      # the scenario's name
    run: str | None                    # the run id
    complete: bool                     # the file is whole and holds the world's Stop
    ticks_recorded: int
    ends_at_s: float                   # the last recorded tick's time
    end_note: str                      # why the recording is not complete ("" if it is)
    stop_reason: str | None            # the world's Stop reason ("horizon" at the end)
    notes: tuple[str, ...]             # what the reader noticed on the way
    tasks: tuple[TaskAnalysis, ...]
    estimates: tuple[EstimateAnalysis, ...]
    links: tuple[LinkAnalysis, ...]
    decisions: tuple[Decision, ...]
    faults: tuple[FaultAnalysis, ...]
    figures: tuple[str, ...] = ()      # the figures written (file names), with ``out``

    @property
    def all_bounds_held(self) -> bool:
        return all(e.held for e in self.estimates)

    @property
    def ok(self) -> bool:
        """Every task satisfied, every bound held, and the recording complete."""
        return all(t.satisfied for t in self.tasks) and self.all_bounds_held and self.complete

    def to_json(self) -> dict:
        """The analysis as a dict of JSON values (before ``jsonio.dumps``): analysis.json."""
        return {"recording": self.recording, "scenario": self.scenario, "run": self.run,
                "complete": self.complete, "ticks_recorded": self.ticks_recorded,
                "ends_at_s": self.ends_at_s, "end_note": self.end_note,
                "stop_reason": self.stop_reason, "notes": list(self.notes),
                "tasks": [t.to_json() for t in self.tasks],
                "estimates": [e.to_json() for e in self.estimates],
                "links": [link.to_json() for link in self.links],
                "decisions": [d.to_json() for d in self.decisions],
                "faults": [f.to_json() for f in self.faults], "ok": self.ok,
                "all_bounds_held": self.all_bounds_held, "figures": list(self.figures)}
