"""Scenario files: TOML, loaded strictly into frozen dataclasses.

A scenario holds everything a run needs: the agents and their dynamics, the
communication edges, k, the STL tasks as text, the disturbance, the coupling
term, horizon, tick, seed, and optional hand-set funnel and observer
parameters. Loading fails on an unknown key, a wrong type, a task naming a
missing agent, a disconnected graph, a cyclic task graph, or an intra-cluster
task pair without a link (Assumption 6); the error names the field.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import graph as graphs
from .. import stl
from ..errors import ScenarioError
from ..faults import PROCESS_KINDS, Fault
from .strict import build


# --- schema -------------------------------------------------------------------

# Sanity bounds on physical values: beyond them the arithmetic of the design overflows
# (g g^T grows like R^2) long before anything is certified.
MAX_ROBOT_SIZE = 10.0   # [m] wheel radius R and body radius L of an omni robot
MAX_COORDINATE = 1e6    # [m] (and rad) a component of x0


@dataclass(frozen=True)
class AgentSpec:
    """One robot. ``model`` is "omni" (state x, y, theta; 3 wheel speeds) or
    "single_integrator" (state of dimension ``dim``, input of the same size)."""

    id: int
    x0: tuple[float, ...]
    model: str = "omni"
    R: float = 0.1        # wheel radius [m] (omni)
    L: float = 0.2        # body radius [m] (omni)
    dim: int = 2          # state dimension (single_integrator)
    coupling_gain: float | None = None  # k_i; defaults to [coupling].gain

    def __post_init__(self):
        if self.id < 1:
            raise ScenarioError(f"agent id must be a positive integer, got {self.id}", "id")
        if self.model not in ("omni", "single_integrator"):
            raise ScenarioError(
                f"unknown model {self.model!r}; expected 'omni' or 'single_integrator'", "model")
        if self.model == "omni":
            if not (self.R > 0 and self.L > 0):
                raise ScenarioError(f"R and L must be > 0, got R={self.R}, L={self.L}", "R")
            if not (self.R <= MAX_ROBOT_SIZE and self.L <= MAX_ROBOT_SIZE):
                raise ScenarioError(f"R and L are at most {MAX_ROBOT_SIZE:g} m (a robot, not a "
                                    f"planet), got R={self.R}, L={self.L}", "R")
            if len(self.x0) != 3:
                raise ScenarioError(
                    f"an omni robot's x0 has 3 components (x, y, theta), got {len(self.x0)}", "x0")
        else:
            if self.dim < 2:
                raise ScenarioError(f"dim must be >= 2 (positions are x[:2]), got {self.dim}",
                                    "dim")
            if len(self.x0) != self.dim:
                raise ScenarioError(f"x0 has {len(self.x0)} components, dim is {self.dim}", "x0")
        if not all(math.isfinite(v) and abs(v) <= MAX_COORDINATE for v in self.x0):
            raise ScenarioError(f"x0 must be finite and within +-{MAX_COORDINATE:g}, got "
                                f"{list(self.x0)}", "x0")

    @property
    def n(self) -> int:
        return 3 if self.model == "omni" else self.dim


@dataclass(frozen=True)
class FunnelSpec:
    """Hand-set funnel for one task: per-conjunct gamma (the text after eq. (25)) and rho_max.

    Each list has one entry per conjunct psi_{i,j} of the task, in text order;
    a scalar applies to all conjuncts. Any field left out is designed.
    """

    rho_max: float | None = None
    gamma0: tuple[float, ...] | None = None
    gamma_inf: tuple[float, ...] | None = None
    l: tuple[float, ...] | None = None
    t_star: float | None = None  # for F and F G: the chosen satisfaction time


@dataclass(frozen=True)
class TaskSpec:
    agent: int
    formula: str
    funnel: FunnelSpec = field(default_factory=FunnelSpec)


@dataclass(frozen=True)
class ObserverBoundSpec:
    """Hand-set performance functions for the estimate of ``target`` by ``estimator``.

    delta bounds |x~| (eq. 12); rho bounds |xi| (eq. 13). Any part left out is designed.
    """

    estimator: int
    target: int
    delta0: float | None = None
    delta_inf: float | None = None
    rho0: float | None = None
    rho_inf: float | None = None
    l: float | None = None


@dataclass(frozen=True)
class DesignSpec:
    """Knobs of the automatic design (section "Prescribed performance functions design")."""

    decay: float = 0.5            # l of every exponential performance function [1/s]
    delta0: float = 2.0           # initial bound on every estimation error component [m]
    delta_inf: float = 0.5        # final bound for estimates no task uses [m]
    estimation_share: float = 0.5  # share of rho_max a task may spend on rho^t in its window
    # rho_max = rho0 + this * (rho_opt - rho0), rho0 = max(rho(0), 0). Near 1: the funnel's
    # upper edge rho < rho_max is a fence the law pushes robots away from (for a distance
    # task, a disk around the partner); halfway (0.5) it stood 2 m from partners in the
    # case study, and the coupling's attraction drove five tasks of one cluster onto it.
    rho_max_position: float = 0.9
    gamma_window: float = 0.9     # gamma(window start) <= this * rho_max (equal when gamma
                                  # decays onto it)
    init_fraction: float = 0.5    # |xi(0)| <= this * rho(0) when drawing initial estimates
    # "random": xi(0) drawn uniformly within it; "worst": every component at +-init_fraction *
    # rho(0), the sign that lowers the readers' robustness (design.start.worst_signs)
    init_direction: str = "random"
    speed: float = 3.5            # [m/s] the top robot speed the certificate assumes (a run
                                  # checks it)
    anchor_radius: float = 0.75   # [m] psi^Bound radius for a taskless agent that estimates read
    # A task that reads estimates starts its funnel at least this * rho_max above rho^t(0).
    reader_head: float = 3.0
    # true: where the knobs above, as given, do not certify the design, it searches them
    # for a choice that does (``design.choose``; minutes on a large swarm). ``swarm design
    # --repair`` searches them first in any case, and writes the choice into its file.
    choose: bool = False
    observers: tuple[ObserverBoundSpec, ...] = ()


@dataclass(frozen=True)
class CouplingSpec:
    """The case study's coupling f_i (printed as x' = -f_i + ...)."""

    gain: float = 0.1      # k_i
    sign: float = -1.0     # -1 as printed (pulls robots together); +1 repels
    epsilon: float = 1e-4


@dataclass(frozen=True)
class PiecewiseValues:
    """One robot's piecewise-constant disturbance: ``w[j]`` is w_i on segment j, one value
    per state component, each within the amplitude."""

    agent: int
    w: tuple[tuple[float, ...], ...]


# What w_i(t) is (dynamics.Disturbance). Every kind keeps |w_ic| <= amplitude (Assumption 1
# (iii)); a design reads the amplitude only (and, for "sines", w at t = 0).
DISTURBANCE_KINDS = ("sines", "adversarial", "adversarial-observer", "piecewise")


@dataclass(frozen=True)
class DisturbanceSpec:
    """The disturbance w_i(t), bounded by ``amplitude`` in every state component.

    ``kind``: "sines" (default), a seeded sum of sines per component; "adversarial", at
    full amplitude against each robot's tasks (w_i = -amplitude tanh(d_i / saturation) per
    component, d_i the gradient of the tasks that move robot i, as its onboard law
    evaluates them; against g u under the zero-order hold and in a continuous run);
    "adversarial-observer", a steady drift at full amplitude along a fixed seeded sign per
    robot and component (the estimators lag a steady drift more than a sign that flips at
    every tick: docs/falsify.md);
    "piecewise", constant over ``segments`` equal parts of the horizon, ``values`` per
    robot (a robot not listed: w = 0). A segment's value acts from the first tick that
    starts in it, so that w is constant within every tick.
    """

    amplitude: float = 1.5
    components: int = 4
    min_frequency: float = 0.05  # Hz
    max_frequency: float = 1.0   # Hz
    kind: str = "sines"
    saturation: float = 0.01     # "adversarial": tanh's scale, a smooth sign of d_i
    segments: int = 1            # "piecewise"
    values: tuple[PiecewiseValues, ...] = ()

    def __post_init__(self):
        if self.amplitude < 0:
            raise ScenarioError(f"must be >= 0, got {self.amplitude}", "amplitude")
        if self.kind not in DISTURBANCE_KINDS:
            raise ScenarioError(f"unknown kind {self.kind!r}; expected one of "
                                f"{', '.join(map(repr, DISTURBANCE_KINDS))}", "disturbance.kind")
        if not (math.isfinite(self.saturation) and self.saturation > 0):
            raise ScenarioError(f"must be a finite number > 0, got {self.saturation}",
                                "disturbance.saturation")
        if not 1 <= self.segments <= MAX_SEGMENTS:
            raise ScenarioError(f"must be in 1..{MAX_SEGMENTS}, got {self.segments}",
                                "disturbance.segments")
        if self.values and self.kind != "piecewise":
            raise ScenarioError(f"values are those of kind = \"piecewise\", not {self.kind!r}",
                                "disturbance.values")
        for n, entry in enumerate(self.values):
            where = f"disturbance.values[{n}].w"
            if len(entry.w) != self.segments:
                raise ScenarioError(f"has {len(entry.w)} rows; segments = {self.segments}",
                                    where)
            for row in entry.w:
                worst = max((abs(v) for v in row), default=0.0)
                if worst > self.amplitude:
                    raise ScenarioError(f"a value of {worst:g} is beyond the amplitude "
                                        f"{self.amplitude:g} (|w| <= amplitude)", where)
        if not 1 <= self.components <= MAX_COMPONENTS:
            raise ScenarioError(f"must be in 1..{MAX_COMPONENTS}, got {self.components}",
                                "disturbance.components")
        if not 0 <= self.min_frequency <= self.max_frequency:
            raise ScenarioError(
                f"need 0 <= min_frequency <= max_frequency, got "
                f"{self.min_frequency}, {self.max_frequency}", "min_frequency")


INTEGRATORS = ("dopri5", "rkc")  # the world's integrators (kernels.INTEGRATORS)
OLDER_INTEGRATOR = "dopri5"  # the one runs of older versions had (their files name none)


@dataclass(frozen=True)
class Scenario:
    name: str
    agents: tuple[AgentSpec, ...]
    edges: tuple[tuple[int, int], ...]
    tasks: tuple[TaskSpec, ...]
    k: int | str = "auto"
    relay: bool = True          # Assumption 3; False is Remark 3's extended neighbourhood
    eta: float = 2.0            # smooth-min sharpness
    horizon: float = 5.0
    tick: float = 0.01          # lockstep network tick [s]
    substep: float = 0.001      # the world's integration step inside a tick [s]
    hold: str = "onboard"       # how an input is held over a tick: "onboard" or "zoh"
    integrator: str = "rkc"     # the world's: "rkc" (stiff-stable) or "dopri5" (physics.py)
    seed: int = 0
    u_max: float | None = None  # actuator bound |u_i| <= u_max; None: the paper's unbounded law
    description: str = ""
    coupling: CouplingSpec = field(default_factory=CouplingSpec)
    disturbance: DisturbanceSpec = field(default_factory=DisturbanceSpec)
    design: DesignSpec = field(default_factory=DesignSpec)
    faults: tuple[Fault, ...] = ()

    # --- derived, cheap accessors ---
    @property
    def agent_ids(self) -> tuple[int, ...]:
        return tuple(a.id for a in self.agents)

    def agent(self, i: int) -> AgentSpec:
        for a in self.agents:
            if a.id == i:
                return a
        raise KeyError(i)

    def comm_graph(self):
        return graphs.communication_graph(self.agent_ids, self.edges)

    def formulas(self) -> dict[int, Any]:
        """Parsed task formula per agent (agents without a task are absent)."""
        return {t.agent: stl.parse(t.formula) for t in self.tasks}

    def task_edges(self) -> list[tuple[int, int]]:
        edges = []
        for i, phi in self.formulas().items():
            edges += [(i, j) for j in sorted(stl.agents_of(phi)) if j != i]
        return edges

    def task_graph(self):
        return graphs.task_graph(self.agent_ids, self.task_edges())

    @property
    def k_value(self) -> int:
        if self.k == "auto":
            return graphs.minimal_k(self.comm_graph(), self.task_graph())
        return int(self.k)

    def to_dict(self) -> dict:
        """Plain data (JSON/TOML-able) of the effective scenario."""
        return _plain(self)

    def replace(self, **changes) -> Scenario:
        return dataclasses.replace(self, **changes)


def _plain(value):
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


# --- strict loading -------------------------------------------------------------

def load(path: str | Path, **overrides) -> Scenario:
    """Load and validate a scenario TOML file; raise ScenarioError naming the field.

    ``overrides`` replace top-level fields (e.g. tick, horizon) and are validated too.
    """
    if overrides:
        changed = load(path).replace(**overrides)
        try:
            validate(changed)
        except ScenarioError as exc:
            raise ScenarioError(f"{exc} (from a command-line override)") from None
        return changed
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file: {exc.strerror}", str(path)) from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text (byte {exc.start} is {exc.object[exc.start]:#04x}); "
                            "a scenario is a TOML file", str(path)) from None
    return loads(text, source=str(path))


def loads(text: str, source: str = "<string>") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", source) from None
    return from_dict(data)


def from_dict(data: dict) -> Scenario:
    """Build a Scenario from plain data (the TOML layout) and check the paper's assumptions."""
    data = dict(data)
    top = data.pop("scenario", None)
    if top is None:
        raise ScenarioError("missing table [scenario]", "scenario")
    if not isinstance(top, dict):
        raise ScenarioError("must be a table", "scenario")
    misplaced = sorted(set(top) & {"agents", "tasks", "coupling", "disturbance", "design", "edges",
                                   "faults"})
    if misplaced:
        raise ScenarioError(
            f"key(s) {misplaced} belong in their own tables ([[agents]], [[tasks]], [coupling], "
            "[disturbance], [design], [graph] edges), not in [scenario]", "scenario")
    merged = dict(top)
    for key in ("agents", "tasks", "coupling", "disturbance", "design", "faults"):
        if key in data:
            merged[key] = data.pop(key)
    if "graph" in data:
        graph_table = data.pop("graph")
        if not isinstance(graph_table, dict):
            raise ScenarioError("must be a table", "graph")
        graph_table = dict(graph_table)
        if "edges" in graph_table:
            merged["edges"] = graph_table.pop("edges")
        if graph_table:
            raise ScenarioError(f"unknown keys {sorted(graph_table)}; expected 'edges'", "graph")
    if data:
        raise ScenarioError(
            f"unknown top-level tables {sorted(data)}; expected scenario, graph, agents, tasks, "
            "coupling, disturbance, design, faults", "<file>")
    for required in ("agents", "edges", "tasks"):
        if required not in merged:
            where = "graph.edges" if required == "edges" else required
            raise ScenarioError("is required", where)
    scenario = build(Scenario, merged, "", root="scenario", places=_FILE_PATH)
    validate(scenario)
    return scenario


# Fields of Scenario that live in another table of the file, for error messages.
_FILE_PATH = {"edges": "graph.edges"}


MAX_TICKS = 1_000_000     # a run keeps every tick's states, estimates and bounds
MAX_SUBSTEPS = 1_000      # world integration steps per tick (a tick is one call of the integrator)
MAX_COMPONENTS = 64       # sines per disturbance component
MAX_SEGMENTS = 10_000     # of a piecewise disturbance


def validate(s: Scenario) -> None:
    """Check a Scenario built in code (or changed with ``replace``) as ``load`` would."""
    ids = s.agent_ids
    if not ids:
        raise ScenarioError("at least one agent is required", "agents")
    seen = set()
    for n, a in enumerate(s.agents):
        if a.id in seen:
            raise ScenarioError(f"duplicate agent id {a.id}", f"agents[{n}].id")
        seen.add(a.id)
    for n, (i, j) in enumerate(s.edges):
        for end in (i, j):
            if end not in seen:
                raise ScenarioError(f"edge ({i}, {j}) names agent {end}, which does not exist",
                                    f"graph.edges[{n}]")
        if i == j:
            raise ScenarioError(f"self-loop ({i}, {j}) is not a communication link",
                                f"graph.edges[{n}]")
    if isinstance(s.k, str):
        if s.k != "auto":
            raise ScenarioError(f"expected an integer >= 1 or \"auto\", got {s.k!r}", "k")
    elif s.k < 1:
        raise ScenarioError(f"expected an integer >= 1 or \"auto\", got {s.k}", "k")
    for name in ("horizon", "tick", "substep", "eta"):
        value = getattr(s, name)
        if not (value > 0 and math.isfinite(value)):
            raise ScenarioError(f"must be a finite number > 0, got {value}", name)
    if s.tick > s.horizon:
        raise ScenarioError(f"must not exceed the horizon ({s.horizon:g} s), got {s.tick:g} s",
                            "tick")
    if s.substep > s.tick:
        raise ScenarioError(f"must not exceed tick={s.tick}, got {s.substep}", "substep")
    per_tick = s.tick / s.substep
    if abs(per_tick - round(per_tick)) > 1e-9 * per_tick:
        raise ScenarioError(f"must divide the tick ({s.tick:g} s) into a whole number of "
                            f"steps, got {s.substep:g} s ({per_tick:.4g} per tick)", "substep")
    if per_tick > MAX_SUBSTEPS * (1 + 1e-9):
        raise ScenarioError(f"{s.substep:g} s is {per_tick:,.0f} integration steps per "
                            f"{s.tick:g} s tick; at most {MAX_SUBSTEPS:,} are taken (a longer "
                            "substep, or a shorter tick)", "substep")
    if s.horizon / s.tick > MAX_TICKS:
        raise ScenarioError(f"horizon {s.horizon:g} s at a {s.tick:g} s tick is "
                            f"{s.horizon / s.tick:.3g} ticks; at most {MAX_TICKS:,} are run "
                            "(every tick of a run is kept in memory)", "horizon")
    if not 0 <= s.seed < 2 ** 63:
        raise ScenarioError(f"must be an integer in 0..2^63-1, got {s.seed}", "seed")
    links = [tuple(sorted(e)) for e in s.edges]
    for n, edge in enumerate(links):
        if edge in links[:n]:
            raise ScenarioError(f"link {tuple(s.edges[n])} is listed twice",
                                f"graph.edges[{n}]")
    if s.hold not in ("onboard", "zoh"):
        raise ScenarioError(f"expected 'onboard' or 'zoh', got {s.hold!r}", "hold")
    if s.integrator not in INTEGRATORS:
        raise ScenarioError(f"expected one of {', '.join(map(repr, INTEGRATORS))}, got "
                            f"{s.integrator!r}", "integrator")
    owners = set()
    for n, t in enumerate(s.tasks):
        where = f"tasks[{n}]"
        if t.agent not in seen:
            raise ScenarioError(f"task assigned to agent {t.agent}, which does not exist",
                                f"{where}.agent")
        if t.agent in owners:
            raise ScenarioError(f"agent {t.agent} has two tasks; conjoin them in one formula",
                                f"{where}.agent")
        owners.add(t.agent)
        phi = stl.parse(t.formula, field=f"{where}.formula")
        if not isinstance(phi, (stl.Always, stl.Eventually, stl.EventuallyAlways)):
            raise ScenarioError("a task must be temporal: G[a,b](...), F[a,b](...) or "
                                "F[a,b] G[c,d] (...)", f"{where}.formula")
        for j in sorted(stl.agents_of(phi)):
            if j not in seen:
                raise ScenarioError(f"formula names agent {j}, which does not exist",
                                    f"{where}.formula")
        dims = {j: s.agent(j).n for j in stl.agents_of(phi)}
        if not stl.predicates_of(phi):
            raise ScenarioError("a task needs at least one predicate (a formula of 'true' "
                                "alone asks nothing)", f"{where}.formula")
        for pred in stl.predicates_of(phi):
            base = pred.predicate if isinstance(pred, stl.Not) else pred
            if isinstance(base, stl.NormPredicate) and not base.bound > 0:
                what = ("is never true" if base.upper != isinstance(pred, stl.Not)
                        else "is always true")
                raise ScenarioError(f"a squared distance compared with {base.bound:g} {what}: "
                                    "the bound must be positive", f"{where}.formula")
            if isinstance(base, stl.LinearPredicate):
                for agent, comp, _ in base.terms:
                    if comp >= dims[agent]:
                        raise ScenarioError(
                            f"x{agent}[{comp}] is out of range: agent {agent} has a state of "
                            f"dimension {dims[agent]}", f"{where}.formula")
        _check_funnel(t.funnel, len(stl.predicates_of(phi)), f"{where}.funnel")
    comm = s.comm_graph()
    tasks = s.task_graph()
    graphs.check_assumptions(comm, tasks)
    k = s.k_value
    need = graphs.minimal_k(comm, tasks)
    if k < need:
        raise ScenarioError(f"k={k} is too small: Corollary 1 needs k >= {need}", "k")
    coupling = s.coupling
    if not (math.isfinite(coupling.epsilon) and coupling.epsilon > 0):
        raise ScenarioError(f"must be a finite number > 0 [m] (at 0, f_i is 0/0 where two "
                            f"robots meet), got {coupling.epsilon}", "coupling.epsilon")
    gains = [("coupling.gain", coupling.gain), ("coupling.sign", coupling.sign)]
    gains += [(f"agents[{n}].coupling_gain", a.coupling_gain) for n, a in enumerate(s.agents)
              if a.coupling_gain is not None]
    for name, value in gains:
        if not math.isfinite(value):
            raise ScenarioError(f"must be a finite number, got {value}", name)
    if not (math.isfinite(s.design.reader_head) and s.design.reader_head >= 0):
        raise ScenarioError(f"must be a finite number >= 0, got {s.design.reader_head}",
                            "design.reader_head")
    if not (math.isfinite(s.design.anchor_radius) and s.design.anchor_radius > 0):
        raise ScenarioError(f"must be a finite number > 0 [m], got {s.design.anchor_radius}",
                            "design.anchor_radius")
    if not s.design.speed > 0:
        raise ScenarioError(f"must be > 0 [m/s], got {s.design.speed}", "design.speed")
    if not 0 <= s.design.init_fraction < 1:
        raise ScenarioError(f"must be in [0, 1) (Assumption 10: |xi(0)| < rho(0)), got "
                            f"{s.design.init_fraction}", "design.init_fraction")
    if s.design.init_direction not in ("random", "worst"):
        raise ScenarioError(f"expected 'random' or 'worst', got {s.design.init_direction!r}",
                            "design.init_direction")
    _check_piecewise(s)
    if s.u_max is not None and not (math.isfinite(s.u_max) and s.u_max > 0):
        raise ScenarioError(f"u_max must be a finite number > 0, got {s.u_max}", "scenario.u_max")
    for n, f in enumerate(s.faults):
        check_fault(s, f, f"faults[{n}]")
        if f.start < s.tick - 1e-12:
            raise ScenarioError(f"a fault starts at tick 1 at the earliest (t >= {s.tick:g} s): "
                                "every agent hears every neighbour once first",
                                f"faults[{n}].start")
    for n, o in enumerate(s.design.observers):
        where = f"design.observers[{n}]"
        if o.target not in graphs.estimated_by(comm, o.estimator, k, s.relay):
            raise ScenarioError(
                f"agent {o.estimator} does not estimate agent {o.target} with k={k}", where)


def _check_piecewise(s: Scenario) -> None:
    """A piecewise disturbance names agents of this scenario, once each, with one value per
    state component."""
    seen: set[int] = set()
    for n, entry in enumerate(s.disturbance.values):
        where = f"disturbance.values[{n}]"
        if entry.agent not in s.agent_ids:
            raise ScenarioError(f"agent {entry.agent} does not exist", f"{where}.agent")
        if entry.agent in seen:
            raise ScenarioError(f"agent {entry.agent} is listed twice", f"{where}.agent")
        seen.add(entry.agent)
        dim = s.agent(entry.agent).n
        for j, row in enumerate(entry.w):
            if len(row) != dim:
                raise ScenarioError(f"has {len(row)} values; agent {entry.agent}'s state has "
                                    f"{dim} components", f"{where}.w[{j}]")


def check_fault(s: Scenario, f: Fault, where: str = "fault") -> None:
    """A fault record names agents and links of this scenario (also for ``swarm fault``)."""
    ids = set(s.agent_ids)
    if f.kind == "partition":
        members = [a for g in f.groups for a in g]
        unknown = sorted(set(members) - ids)
        if unknown:
            raise ScenarioError(f"partition names agents {unknown}, which do not exist", where)
        if len(members) != len(set(members)):
            raise ScenarioError("an agent appears in two partition groups", where)
    elif f.kind in PROCESS_KINDS:
        if f.agent not in ids:
            raise ScenarioError(f"agent {f.agent} does not exist", f"{where}.agent")
    else:  # drop, loss or delay: Fault has checked that it names both ends
        assert f.source is not None and f.target is not None
        if tuple(sorted((f.source, f.target))) not in {tuple(sorted(e)) for e in s.edges}:
            raise ScenarioError(f"({f.source}, {f.target}) is not a communication link", where)


def _check_funnel(f: FunnelSpec, conjuncts: int, where: str) -> None:
    for name in ("gamma0", "gamma_inf", "l"):
        values = getattr(f, name)
        if values is not None and len(values) not in (1, conjuncts):
            raise ScenarioError(
                f"has {len(values)} values; the formula has {conjuncts} conjuncts",
                f"{where}.{name}")
