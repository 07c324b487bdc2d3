"""The records of a design: what ``design.design`` produces and every law reads.

Paper references: eq. (8), the exponential performance functions (``Exponential``);
Example 3 and the case study, rho^t (``rho_t_value``, saturated as ``design.py`` says);
Gamma = gamma - rho^t (before eq. 28) and its smooth minimum (eq. 31). A ``Design`` holds
the observer bounds delta and rho of every estimate (``EstimateBound``), the funnel of
every task (``TaskFunnel``, one ``ConjunctFunnel`` per conjunct) and the paper's conditions,
evaluated (``Check``). The laws (``laws``, ``node``, ``physics``, ``sim``) import these
records and nothing of the procedure that makes them, which imports the laws in turn
(Step C evaluates the funnels, the tick certificate runs the loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import graph as graphs
from . import stl
from .scenarios.scenario import Scenario

@dataclass(frozen=True)
class Check:
    """One condition of the paper, evaluated: ``margin > 0`` means it holds."""

    condition: str
    subject: str
    margin: float
    detail: str = ""
    # What the check takes for granted beyond the paper's conditions (e.g. Step C holding
    # only with formation members at their best place, not at their worst): a check that
    # holds with a caveat holds, and the design is then not certified.
    caveat: str = ""
    # For a caveat: how far its condition is from being shown, relative (0 when shown or
    # not measured); a repair (design.repair) steers by it.
    short: float = 0.0

    @property
    def ok(self) -> bool:
        return bool(self.margin > 0)


# --- performance functions -------------------------------------------------------

@dataclass(frozen=True)
class Exponential:
    """rho(t) = (v0 - vinf) exp(-l t) + vinf, eq. (8)."""

    v0: float
    vinf: float
    l: float

    def __call__(self, t):
        return (self.v0 - self.vinf) * np.exp(-self.l * np.asarray(t, dtype=float)) + self.vinf

    def derivative(self, t):
        return -self.l * (self.v0 - self.vinf) * np.exp(-self.l * np.asarray(t, dtype=float))

    def scaled(self, c: float) -> Exponential:
        return Exponential(c * self.v0, c * self.vinf, self.l)

    def to_dict(self) -> dict:
        return {"v0": self.v0, "vinf": self.vinf, "l": self.l}


def rho_t_value(kind: str, r: float, delta_pred):
    """rho^t of one predicate from the bound ``delta_pred`` on its estimated part.

    kind "upper": ||v||^2 <= r^2 (Example 3, saturated); "lower": ||v||^2 >= r^2,
    where ||v_hat|| >= r + delta suffices, i.e. rho^t = 2 r delta + delta^2;
    "linear": |a . x~| <= sum |a_k| delta_k = delta_pred.
    """
    d = np.asarray(delta_pred, dtype=float)
    if kind == "upper":
        m = np.maximum(r - d, 0.0)
        return r * r - m * m  # m * m, not m ** 2: exactly 0 at delta = 0 (pow may round apart)
    if kind == "lower":
        return 2.0 * r * d + d * d
    return d


def rho_t_derivative(kind: str, r: float, delta_pred, delta_pred_dot):
    d = np.asarray(delta_pred, dtype=float)
    if kind == "upper":
        return 2.0 * np.maximum(r - d, 0.0) * delta_pred_dot
    if kind == "lower":
        return (2.0 * r + 2.0 * d) * delta_pred_dot
    return np.asarray(delta_pred_dot, dtype=float)


# --- design records ----------------------------------------------------------------

@dataclass(frozen=True)
class EstimateBound:
    """Bounds of the estimate of ``target`` made by ``estimator`` (every state component).

    ``delta`` bounds |x~| (eq. 12), ``rho`` bounds |xi| (eq. 13); ``used_by`` lists the
    agents whose task reads this estimate.
    """

    estimator: int
    target: int
    delta: Exponential
    rho: Exponential
    used_by: tuple[int, ...] = ()


@dataclass(frozen=True)
class ConjunctFunnel:
    """Funnel of one conjunct psi_{i,j}: gamma_{i,j} and what its rho^t depends on."""

    predicate: object
    kind: str                        # "upper", "lower" or "linear"
    r: float                         # sqrt(bound) for norm predicates, 0 for linear
    estimated: tuple[tuple[int, float], ...]  # (estimated agent, weight on its delta)
    gamma: Exponential

    def delta_pred(self, bounds: dict[tuple[int, int], EstimateBound], owner: int, t):
        total = np.zeros_like(np.asarray(t, dtype=float))
        for agent, weight in self.estimated:
            total = total + weight * bounds[(owner, agent)].delta(t)
        return total

    def delta_pred_dot(self, bounds, owner: int, t):
        total = np.zeros_like(np.asarray(t, dtype=float))
        for agent, weight in self.estimated:
            total = total + weight * bounds[(owner, agent)].delta.derivative(t)
        return total


@dataclass(frozen=True)
class TaskFunnel:
    """The funnel constraint (eq. 30) of one agent's task."""

    agent: int
    formula: object
    window: tuple[float, float]
    rho_max: float
    rho_opt: float
    rho_init: float            # smooth robustness at the initial (estimated) state
    conjuncts: tuple[ConjunctFunnel, ...]
    known: tuple[int, ...]     # agents whose true state the task reads
    estimated: tuple[int, ...]  # agents the task reads through the owner's estimates


@dataclass
class Design:
    """Everything designed for a scenario: what each agent's laws read."""

    scenario: Scenario
    k: int
    eta: float
    matrices: dict[int, graphs.KhopMatrices]
    bounds: dict[tuple[int, int], EstimateBound]
    tasks: dict[int, TaskFunnel]
    initial_estimates: dict[tuple[int, int], np.ndarray]
    checks: list[Check] = field(default_factory=list)
    admissible_ratio: dict[int, float] = field(default_factory=dict)
    tick_certified: float = math.inf   # the largest tick the box bound of the observer admits
    tick_binding: tuple | None = None  # (estimator, target, component, t, level) where tightest
    requested_tick: float | None = None  # the scenario's tick, when the design lowered it
    anchors: dict[int, Anchor] = field(default_factory=dict)  # tasks the design added
    tightened: dict[int, Tightening] = field(default_factory=dict)  # goals it narrowed
    speed: float = math.nan      # [m/s] the top speed the certificates assume (start_speed)
    start_speed: tuple = ()      # (robot, |p'(0)|): the fastest robot of the loop at t = 0
    # agent -> rho_max_position its task's rho_max was lowered to, so that Step C holds
    lowered: dict[int, float] = field(default_factory=dict)
    # DesignSpec field -> (given, chosen): the free parameters the design moved so that its
    # conditions hold (``design.choose``); empty when the values as given serve
    chosen: dict[str, tuple[float, float]] = field(default_factory=dict)
    chosen_tried: int = 0  # how many choices the search designed
    # target -> the implicit slope of its estimators' backward-Euler step (laws.observer_slope);
    # a target not here steps each estimator with its own M_jj
    observer_slopes: dict[int, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.ok]

    def caveats(self) -> list[Check]:
        """Checks that hold only on an assumption of their own (``Check.caveat``)."""
        return [c for c in self.checks if c.ok and c.caveat]

    @property
    def certified(self) -> bool:
        """Every condition holds, and none rests on a caveat."""
        return self.ok and not self.caveats()

    @property
    def status(self) -> str:
        """What ``swarm design`` says of it: "certified"; "caveat" when every condition
        holds, some only on a caveat (it runs, but nothing certifies it); "refused" when a
        condition fails."""
        return "certified" if self.certified else "caveat" if self.ok else "refused"

    def rho_t(self, agent: int, t) -> np.ndarray:
        """rho^t_{i,j}(t) of every conjunct of ``agent``'s task, shape (z,) or (z, len(t))."""
        task = self.tasks[agent]
        return np.array([rho_t_value(c.kind, c.r, c.delta_pred(self.bounds, agent, t))
                         for c in task.conjuncts])

    def Gamma(self, agent: int, t) -> np.ndarray:
        """Gamma_{i,j}(t) = gamma_{i,j}(t) - rho^t_{i,j}(t) (defined before eq. 28) of every
        conjunct."""
        task = self.tasks[agent]
        return np.array([c.gamma(t) for c in task.conjuncts]) - self.rho_t(agent, t)

    def Gamma_bar(self, agent: int, t: float) -> float:
        """Smooth minimum of the Gamma_{i,j} (eq. 31)."""
        return stl.smooth_min(self.Gamma(agent, t), self.eta)

    def task_origin(self, agent: int) -> dict:
        """Whether the design added ``agent``'s task (an anchor) or narrowed its goal."""
        narrowed = self.tightened.get(agent)
        return {"added_by_design": agent in self.anchors,
                "narrowed_from": narrowed.before if narrowed else None}


# --- the speeds the certificates take (Assumption 1 (iii) and the coupling bound them) ---

def free_speed(design, agent: int) -> float:
    """Bound on |p_dot| of a robot with no input: disturbance and coupling."""
    s = design.scenario
    gain = s.agent(agent).coupling_gain
    k = s.coupling.gain if gain is None else gain
    return math.sqrt(2.0) * s.disturbance.amplitude + abs(k) * (len(s.agents) - 1)


def driven_agents(design) -> set[int]:
    """Agents whose input some task's law sets: every known agent of a task (eq. (34))."""
    return {a for task in design.tasks.values() for a in task.known}


def speed_bound(design, agent: int, driven: set[int] | None = None) -> float:
    """The top speed the certificate takes for ``agent``: ``DesignSpec.speed`` for a
    robot some law drives, the (sound) drift bound ``free_speed`` for one no law moves."""
    driven = driven_agents(design) if driven is None else driven
    if agent in driven:
        return design.speed
    return free_speed(design, agent)


# --- the tasks the design adds or narrows (Remark 9; made in augment.py) -----------

@dataclass(frozen=True)
class Anchor:
    """A task the design adds: psi^Bound of Remark 9 for an agent with no task of its own
    that other clusters read through estimates. No law would move it, so nothing would
    bound where it drifts, and Step C could not hold for its readers. The anchor keeps
    it within ``DesignSpec.anchor_radius`` of a centre chosen for its readers
    (``_anchor_centre``), from the first window that reads it to the horizon. It is a
    task like any other: designed, checked and run with the same laws."""

    agent: int
    text: str
    formula: object
    readers: tuple[int, ...]


@dataclass(frozen=True)
class Tightening:
    """A goal region the design narrowed: agent ``agent``'s conjunct ``|p - c|^2 <= r^2``
    becomes ``|p - c'|^2 <= r'^2`` with the disk (c', r') inside (c, r), so the new task
    implies the user's (it is psi ∧ psi^Bound of Remark 9 with the bound inside psi)."""

    agent: int
    before: str
    after: str
    readers: tuple[int, ...]


# --- what a task reads ---------------------------------------------------------------

def task_slots(comm, agent: int, formula) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Split the agents of ``agent``'s task into known (itself, neighbours) and estimated."""
    neighbours = set(comm.neighbors(agent))
    known: list[int] = []
    estimated: list[int] = []
    for j in sorted(stl.agents_of(formula)):
        (known if j == agent or j in neighbours else estimated).append(j)
    return tuple(known), tuple(estimated)


def predicate_kind(pred) -> tuple[str, stl.Predicate]:
    """("upper" | "lower" | "linear", base predicate) after folding a negation."""
    negated = isinstance(pred, stl.Not)
    base = pred.predicate if negated else pred
    if isinstance(base, stl.NormPredicate):
        upper = base.upper != negated
        return ("upper" if upper else "lower"), base
    return "linear", base


def task_view(task: TaskFunnel, x: dict[int, np.ndarray], estimates) -> dict[int, np.ndarray]:
    """The states a task's robustness reads: true for known agents, the owner's estimates else."""
    view = {j: x[j] for j in task.known}
    for j in task.estimated:
        view[j] = estimates[(task.agent, j)]
    return view
