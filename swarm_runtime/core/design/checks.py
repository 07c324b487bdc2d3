"""The conditions of the paper, evaluated on a design: eq. (14), Lemma 5, Assumptions 9
and 10, conditions (i)-(iii), Theorem 2's rank and Step C (``feasibility``), the tick; and
the comparison of eqs. (14) and (15) of Proposition 1.

Each condition is a ``Check`` with its margin; ``design.design`` attaches them to the
design, and never raises for a failed one.
"""

from __future__ import annotations

import math

import numpy as np

from .. import dynamics
from . import feasibility, joint, reach
from .. import graph as graphs
from .. import stl
from .. import records
from ..records import predicate_kind
from .tick import LEVEL_CAP, certificate_horizon, observer_levels, observer_rows, speed_reason

from ..records import Check, Design, rho_t_value  # noqa: F401 - Check: named here too


def _time_grid(d: Design) -> np.ndarray:
    """Times where the conditions are evaluated: dense to the horizon, then a tail to
    where every exponential has settled (40 / slowest rate), so that condition (i),
    which the paper asks for all t >= 0, is not only checked on the horizon."""
    end = max([d.scenario.horizon] + [t.window[1] for t in d.tasks.values()])
    rates = [c.gamma.l for t in d.tasks.values() for c in t.conjuncts if c.gamma.l > 0]
    rates += [b.delta.l for b in d.bounds.values() if b.delta.l > 0]
    settle = end + 40.0 / min(rates) if rates else end
    return np.unique(np.concatenate([np.linspace(0.0, end, 4001),
                                     np.geomspace(max(end, 1e-3), max(settle, end + 1), 200),
                                     [w for t in d.tasks.values() for w in t.window]]))


def _cell_text(a: float, b: float) -> str:
    return f"t in [{a:.3f}, inf)" if np.isinf(b) else f"t in [{a:.3f}, {b:.3f}]"


def _gamma_bar(G: np.ndarray, eta: float) -> np.ndarray:
    """Gamma_bar (eq. 31) over time from the conjuncts' Gamma, shape (z, T) -> (T,)."""
    return stl._smooth_min_axis0(G, eta) if G.shape[0] > 1 else G[0]


def check_design(d: Design, robust: bool = True, tick: bool = True) -> list[Check]:
    """Evaluate eq. (14), Lemma 5, Assumption 10 and conditions (i)-(iii); ``tick=False``
    leaves out the tick's certificate."""
    from .start import initial_states
    checks: list[Check] = []
    grid = _time_grid(d)
    x0 = initial_states(d.scenario)

    for target, mats in d.matrices.items():
        if not mats.order:
            continue
        checks.append(Check("Lemma 5: M_i positive definite", f"M_{target}",
                            mats.min_eigenvalue(), "lambda_min(M_i)"))
        A = np.abs(mats.M_inv)
        rho = np.array([d.bounds[(j, target)].rho(grid) for j in mats.order])
        delta = np.array([d.bounds[(j, target)].delta(grid) for j in mats.order])
        slack = delta - A @ rho
        # Relative margin: an equality design sits at rounding error from zero.
        rel = slack / np.maximum(delta, 1e-300)
        cell = np.unravel_index(np.argmin(rel), rel.shape)  # (estimator row, time)
        checks.append(Check("eq. (14): sum_r |M_i^-1|_jr rho_r <= delta_j",
                            f"estimates of {target}",
                            float(rel[cell]) + 1e-9,
                            f"worst at estimator {mats.order[cell[0]]}, t={grid[cell[1]]:.3f}: "
                            f"slack {slack[cell]:.3e}"))
        for j in mats.order:
            b = d.bounds[(j, target)]
            if b.rho.vinf <= 0 or b.rho.v0 < b.rho.vinf:
                checks.append(Check("rho(0) >= rho(inf) > 0", f"rho_{target}^{j}",
                                    min(b.rho.vinf, b.rho.v0 - b.rho.vinf),
                                    f"rho(0)={b.rho.v0}, rho(inf)={b.rho.vinf}"))

        # Assumption 10, from the definition of xi at the initial estimates.
        xi0 = initial_disagreement(d, target, x0)
        for r, j in enumerate(mats.order):
            rho0 = d.bounds[(j, target)].rho.v0
            margin = rho0 - float(np.max(np.abs(xi0[r])))
            checks.append(Check("Assumption 10: |xi(0)| < rho(0)", f"xi_{target}^{j}", margin,
                                f"max|xi(0)|={np.max(np.abs(xi0[r])):.4g}, rho(0)={rho0:.4g}"))

    margins_iii = {}
    # Conditions (i), (ii) and gamma <= rho_max are asked for every t (in the window, or
    # t >= 0): each is bounded over every cell between the grid's points, and over the
    # tail from its last point to infinity (``reach.conjunct_Gamma_range``), not
    # only at the points.
    cell_a = grid
    cell_b = np.append(grid[1:], np.inf)
    for i, task in d.tasks.items():
        checks.append(Check("0 < rho_max < rho_opt", f"phi_{i}",
                            min(task.rho_max, task.rho_opt - task.rho_max),
                            f"rho_max={task.rho_max:.4g}, rho_opt={task.rho_opt:.4g}"))
        G_low, _ = reach.conjunct_Gamma_range(d, i, cell_a, cell_b)
        w0, w1 = task.window
        for n, c in enumerate(task.conjuncts):
            label = f"phi_{i} conjunct {n + 1}"
            worst = int(np.argmin(G_low[n]))
            checks.append(Check("(i) Gamma > 0", label, float(G_low[n, worst]),
                                f"least bound {G_low[n, worst]:.4g} over "
                                f"{_cell_text(cell_a[worst], cell_b[worst])}"))
            # rho^t rises with delta_pred, each delta is monotone (eq. (8)): the largest
            # rho^t of the window is at most rho^t of the sum of the ends' largest deltas.
            d_max = sum(w * reach.delta_max(d, i, m, w0, w1) for m, w in c.estimated)
            max_rt = float(rho_t_value(c.kind, c.r, d_max))
            checks.append(Check("(ii) rho_max - max_window rho^t > 0", label,
                                task.rho_max - max_rt,
                                f"rho_max={task.rho_max:.4g}, max rho^t={max_rt:.4g} "
                                f"over [{w0:g}, {w1:g}]"))
            # gamma is monotone (eq. (8)): its largest in the window is at an end.
            g_win = max(float(c.gamma(w0)), float(c.gamma(w1)))
            checks.append(Check("gamma <= rho_max in the window", label,
                                task.rho_max - g_win + 1e-9,
                                f"largest gamma over [{w0:g}, {w1:g}] {g_win:.4g}, "
                                f"rho_max={task.rho_max:.4g}"))
            # The proof of Theorem 2 takes gamma non-increasing (Step A: X(t2) within
            # X(t1) for t1 < t2); gamma' = -l (gamma0 - gamma_inf) e^{-lt}.
            rise = c.gamma.l * (c.gamma.vinf - c.gamma.v0)
            if rise > 0:
                checks.append(Check("gamma non-increasing (Theorem 2, Step A)", label, -rise,
                                    f"gamma0={c.gamma.v0:.4g}, gamma_inf={c.gamma.vinf:.4g}, "
                                    f"l={c.gamma.l:.4g}: gamma rises; give gamma0 >= "
                                    "gamma_inf"))
            margins_iii[(i, n)] = max_rt
        # The funnel the law divides by is the smooth minimum Gamma_bar (eq. 31), lower
        # than min_j Gamma_j by up to ln(z)/eta: it must stay positive too. It is
        # non-decreasing in each Gamma_j, so the conjuncts' bounds bound it.
        G_bar_low = _gamma_bar(G_low, d.eta)
        worst = int(np.argmin(G_bar_low))
        checks.append(Check("(i) Gamma_bar > 0 (eq. 31)", f"phi_{i}", float(G_bar_low[worst]),
                            f"least bound {G_bar_low[worst]:.4g} over "
                            f"{_cell_text(cell_a[worst], cell_b[worst])}"))
        G_bar = _gamma_bar(d.Gamma(i, grid[:1]), d.eta)
        G0 = float(G_bar[0])
        checks.append(Check("Assumption 10: -Gamma(0) < rho_hat(0) - rho_max", f"phi_{i}",
                            task.rho_init - task.rho_max + G0,
                            f"rho_hat(0)={task.rho_init:.4g}, rho_max={task.rho_max:.4g}, "
                            f"Gamma_bar(0)={G0:.4g}"))
        checks.append(Check("Assumption 10: rho_hat(0) < rho_max", f"phi_{i}",
                            task.rho_max - task.rho_init,
                            f"rho_hat(0)={task.rho_init:.4g}, rho_max={task.rho_max:.4g}"))

    dims = {a.id: a.n for a in d.scenario.agents}
    value, (i, n), _ = joint.joint_feasibility(
        {i: t.formula for i, t in d.tasks.items()}, margins_iii, x0, dims)
    checks.append(Check("(iii) sup_x min [rho_ij(x) - max rho^t_ij] > 0", "all tasks", value,
                        f"binding conjunct: phi_{i} conjunct {n + 1}"))
    checks += theorem2_preconditions(d)
    if d.scenario.u_max is not None:
        checks += input_authority_checks(d, grid)
    if tick:
        checks.append(tick_check(d))
    if robust and all(c.ok for c in checks):
        # The robust check is the costly one; it only matters once the rest holds.
        checks += feasibility.robust_checks(d)
    return checks


TICK_CONDITION = ("tick: the sampled observer keeps |xi| < rho at every tick and between "
                  "(box bound, a sufficient condition of this design)")


def tick_check(d: Design) -> Check:
    """eq. (13) for the sampled observer at the tick the design runs (docs/tick.md).

    The box bound of ``design.tick.observer_levels`` over ``certificate_horizon`` (the
    horizon, or the last task window's end if later), from the initial
    levels the design draws within (``init_fraction``), with the targets' rates bounded by
    ``component_speeds``. The margin is how far the largest level stays below 1.
    """
    s = d.scenario
    rows = observer_rows(d)
    levels = observer_levels(rows, s.tick, certificate_horizon(d))
    subject = f"tick {s.tick * 1e3:.4g} ms"
    if rows.a0.size == 0:
        return Check(TICK_CONDITION, subject, math.inf, "no estimates")
    q = levels.row
    where = (f"x^{rows.estimator[q]}_{rows.target[q]}[{rows.component[q]}] at "
             f"t={levels.time:.3f}")
    detail = (f"|xi|/rho <= {levels.level:.4f} at the ticks ({where}), "
              f"<= {levels.between:.4f} between them; from |xi(0)| <= "
              f"{s.design.init_fraction:g} rho(0), targets at most {d.speed:.3g} m/s"
              f"{speed_reason(d)}; largest certified tick {d.tick_certified * 1e3:.4g} ms")
    if not levels.holds and d.tick_binding:
        _, target, _, _, _ = d.tick_binding
        # rho is common to the estimators of one target, so every reader of x_target counts.
        readers = sorted({i for b in d.bounds.values() if b.target == target for i in b.used_by})
        detail += (f", below the least tick the design runs ({s.tick * 1e3:g} ms): the "
                   f"estimates of x_{target} have little room in rho, because "
                   f"{', '.join(f'phi_{i}' for i in readers) or 'no task'} read(s) them "
                   "with little room (a distance bound much looser than the task's other "
                   "conjuncts); loosen those conjuncts, lower [design] init_fraction, or set "
                   "[design] speed to your robots' real top speed if it is lower")
    return Check(TICK_CONDITION, subject, LEVEL_CAP - levels.worst, detail)


def theorem2_preconditions(d: Design) -> list[Check]:
    """Assumption 9 (i) and (iii) and the rank condition of Theorem 2, per task.

    - (i) concavity: "<=" norm predicates and linear ones are concave; a ">=" norm
      predicate (avoidance) is convex, so the theorem says nothing about the task.
    - rank: the diagonal of Lambda (Step B) is d rho_i / d x_i, so the task must read
      its owner's own state.
    - (iii) well-posedness: the owner's place must be bounded while its funnel holds:
      a "<=" conjunct on its own position, or on the distance to an agent that is
      bounded in turn (Remark 9: psi^Bound, or the hierarchy of Theorem 2's Step C).
    """
    checks = []
    for i, task in sorted(d.tasks.items()):
        convex = [n + 1 for n, c in enumerate(task.conjuncts) if c.kind == "lower"]
        checks.append(Check("Assumption 9 (i): every predicate concave", f"phi_{i}", 1.0,
                            caveat=f"conjunct(s) {convex} are '>=' (avoidance): convex, so "
                            f"Theorem 2 says nothing of phi_{i}; the laws run it, and no "
                            "guarantee is shown for it" if convex else ""))
        if not convex:
            shown, not_shown, short = stationary_only_at_the_maximum(d, i)
            checks.append(Check(STATIONARY, f"phi_{i}", 1.0, "shown" if shown else "",
                                caveat="" if shown else not_shown, short=short))
        reads_owner = any(i in stl.agents_of(c.predicate) for c in task.conjuncts)
        checks.append(Check("Theorem 2 rank: the task reads its owner's state", f"phi_{i}",
                            1.0 if reads_owner else -1.0,
                            "" if reads_owner else f"no predicate of phi_{i} reads x_{i}"))
    bounded, why = well_posed(d)
    for i in sorted(d.tasks):
        checks.append(Check(WELL_POSED, f"phi_{i}", 1.0 if i in bounded else -1.0,
                            "" if i in bounded else why[i]))
    return checks


WELL_POSED = "Assumption 9 (iii): well-posed (bounded in the hierarchy)"
STATIONARY = "Assumption 9 (i): d rho / d x_i = 0 only at the global maximum"
STATIONARY_CELLS = 32  # cells of [0, end] on which the mixed case is bounded
STATIONARY_SPLITS = 5  # times a cell the bound does not show is halved


def stationary_only_at_the_maximum(d: Design, i: int) -> tuple[bool, str, float]:
    """Assumption 9 (i)'s second half on the funnel set: (shown, why not, how far short:
    (rho_max - the level found) / |rho_max|, 0 where no level is found).

    rho_bar (eq. (32)) is a smooth minimum of concave predicates, so concave: -1/eta ln
    sum exp(-eta P_k) is concave and non-decreasing in each P_k. (a) Where every predicate
    reads the owner alone, d rho_bar / d x_i = 0 is a stationary point of a concave
    function of x_i, i.e. its global maximum rho_opt, and rho_max < rho_opt (checked) keeps
    it out of the funnel rho_bar < rho_max. (b) A task of one predicate: a pair
    |p_i - p_j - d|^2 <= r^2 has gradient -2 (p_i - p_j - d), zero only where P = r^2, its
    global maximum, wherever p_j is; a linear one a . x + b has the constant gradient a_i,
    never zero if it reads x_i. (c) Otherwise the gradient in x_i vanishes where x_i
    maximises rho_bar with the other agents held, at the level phi(x_rest) = max_{x_i}
    rho_bar, and that is below rho_max for some places of the others (a goal and a partner
    far from it: the compromise point), which may be inside the funnel. It is excluded on
    [0, end] cell by cell if the others' disks (``reach.agent_disks``, widened by
    sqrt(2) delta where estimated) keep phi >= rho_max: phi(x_rest) >= max_p psi(p), with
    psi the smooth minimum of each predicate's least value over those disks (exact for a
    goal, r^2 - (|p - c_j - d| + R_j)^2 for a pair, a . p + the least of the rest for a
    linear predicate), a concave function of p maximised numerically (a lower bound
    whatever the solver finds). Where it is not excluded, it is not shown: a caveat.
    """
    task = d.tasks[i]
    others = set().union(*(stl.agents_of(c.predicate) for c in task.conjuncts)) - {i}
    if not others:
        return True, "", 0.0  # (a)
    if len(task.conjuncts) == 1:  # (b)
        kind, base = predicate_kind(task.conjuncts[0].predicate)
        if kind == "upper":
            return True, "", 0.0
        if isinstance(base, stl.LinearPredicate) and any(
                a == i and comp in (0, 1) for a, comp, _ in base.terms):
            return True, "", 0.0
    for c in task.conjuncts:
        base = predicate_kind(c.predicate)[1]
        if isinstance(base, stl.LinearPredicate) and any(
                a != i and comp not in (0, 1) for a, comp, _ in base.terms):
            return False, (f"not shown: phi_{i} has a linear predicate on another agent's "
                           "non-position state; d rho / d x_i may vanish below the global "
                           "maximum (Assumption 9 (i)), and Theorem 2's rank argument needs it "
                           "not to"), 0.0
    from scipy import optimize
    end = max(d.scenario.horizon, task.window[1])
    edges = np.linspace(0.0, end, STATIONARY_CELLS + 1)
    start = np.asarray(d.scenario.agent(i).x0[:2], float)
    # A cell where the bound does not show it is halved, down to STATIONARY_SPLITS times
    # (the disks of a shorter cell are smaller): each half is bounded over all its times.
    cells = [(a, b, 0) for a, b in zip(edges[:-1], edges[1:])]
    failed: tuple[float, float, float] | None = None  # the first cell not shown: a, b, level
    worst = math.inf  # the least level over the cells not shown
    while cells:
        a, b, depth = cells.pop(0)
        disks = reach.agent_disks(d, a, b)
        psi = _least_robustness(d, i, disks, a, b)
        if psi is None:
            return False, (f"not shown: at t in [{a:.3f}, {b:.3f}] an agent phi_{i} reads has "
                           "no bounded disk"), 0.0
        best = optimize.minimize(lambda p, psi=psi: -psi(p), start, method="Nelder-Mead",
                                 options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 400})
        start = best.x
        level = psi(best.x)
        if level >= task.rho_max:
            continue
        if failed is None and depth < STATIONARY_SPLITS:
            mid = 0.5 * (a + b)
            cells[:0] = [(a, mid, depth + 1), (mid, b, depth + 1)]
            continue
        # Not shown here; the rest of the coarse cells, unsplit, say how far short it is.
        failed = (a, b, level) if failed is None else failed
        worst = min(worst, level)
        cells = [c for c in cells if c[2] == 0]
    if failed is not None:
        a, b, level = failed
        return False, (
            f"not shown: at t in [{a:.4g}, {b:.4g}], with agent(s) {sorted(others)} "
            f"where their funnels let them be, phi_{i}'s best level over x_{i} is only "
            f"known to be {level:.4g} (rho_max {task.rho_max:.4g}; the least over [0, "
            f"{end:g}] {worst:.4g}): d rho / d x_{i} may vanish inside the funnel there "
            "(Assumption 9 (i)), and Theorem 2's rank argument (Step B) needs it not to"), \
            (task.rho_max - worst) / max(abs(task.rho_max), 1e-9)
    # The tail after ``end``: the disks grow with the assumed speed, so it is not bounded
    # here; the funnels have settled by then.
    return True, "", 0.0


def _least_robustness(d: Design, i: int, disks, a: float, b: float):
    """psi(p): the smooth minimum over phi_i's predicates of their least value with p_i = p
    and every other agent anywhere in its disk (see ``stationary_only_at_the_maximum``);
    None if a disk is unbounded."""
    task = d.tasks[i]
    place: dict[int, tuple[np.ndarray, float]] = {}
    for m in set().union(*(stl.agents_of(c.predicate) for c in task.conjuncts)) - {i}:
        disk = disks[m]
        if not disk.bounded:
            return None
        widen = (math.sqrt(2.0) * reach.delta_max(d, i, m, a, b)
                 if m in task.estimated else 0.0)
        place[m] = (np.asarray(disk.centre, float), disk.radius + widen)
    # Each term: (gradient in p, offset, target, r^2, R) with value
    #   linear:  gradient . p + offset
    #   norm:    r^2 - (|p - target| + R)^2   (R = 0, target = c for a goal)
    #   neither: offset (a pair of two other agents, at its least)
    linear, norm, constant = [], [], []
    for c in task.conjuncts:
        kind, base = predicate_kind(c.predicate)
        if isinstance(base, stl.LinearPredicate):
            sign = -1.0 if isinstance(c.predicate, stl.Not) else 1.0
            own = np.zeros(2)
            rest = sign * base.const
            weights = {m: np.zeros(2) for m in place}
            for agent, comp, coeff in base.terms:
                (own if agent == i else weights[agent])[comp] += sign * coeff
            for m, (centre, R) in place.items():
                rest += float(weights[m] @ centre) - float(np.linalg.norm(weights[m])) * R
            linear.append((own, rest))
            continue
        r2, offset = base.bound, np.asarray(base.offset, float)  # "upper": r^2 - |v|^2
        if len(base.agents) == 1:
            norm.append((offset, r2, 0.0))
            continue
        first, second = base.agents
        if i not in base.agents:
            (ca, Ra), (cb, Rb) = place[first], place[second]
            worst = float(np.linalg.norm(ca - cb - offset)) + Ra + Rb
            constant.append(r2 - worst * worst)
            continue
        centre, R = place[second if first == i else first]
        norm.append((centre + (offset if first == i else -offset), r2, R))

    def psi(p) -> float:
        p = np.asarray(p, float)
        values = ([float(g @ p) + k for g, k in linear]
                  + [r2 - (float(np.linalg.norm(p - q)) + R) ** 2 for q, r2, R in norm]
                  + constant)
        return float(stl.smooth_min(np.array(values), d.eta))
    return psi


def _recession_direction(equal: list, above: list, k: int) -> np.ndarray | None:
    """A nonzero v with E v = 0 and G v >= 0 (rows of length k), or None if only v = 0.

    The superlevel sets {P_j >= C} of concave predicates share one recession cone: v with
    A v = 0 for every "<=" norm predicate ||A x - d||^2 <= r^2, and a . v >= 0 for every
    linear one a . x + b >= 0. A nonempty convex set is bounded iff that cone is {0}, and
    then for every level C at once, as Assumption 9 (iii) asks. {v : E v = 0, G v >= 0}
    is {0} iff, on the null space Z of E, H = G Z has full column rank and a lambda > 0
    with H^T lambda = 0 (Gordan/Stiemke), found here as an LP with lambda >= 1.
    """
    from scipy import linalg, optimize
    Z = linalg.null_space(np.array(equal, float)) if equal else np.eye(k)
    if Z.shape[1] == 0:
        return None
    if not above:
        return Z[:, 0]
    H = np.array(above, float) @ Z
    if np.linalg.matrix_rank(H) < Z.shape[1]:
        return Z @ linalg.null_space(H)[:, 0]
    lp = optimize.linprog(np.zeros(len(H)), A_eq=H.T, b_eq=np.zeros(H.shape[1]),
                          bounds=[(1.0, None)] * len(H), method="highs")
    if lp.status == 0:
        return None
    # No positive combination vanishes: some w has H w >= 0, H w != 0 (maximise it).
    cone = optimize.linprog(-H.sum(axis=0), A_ub=-H, b_ub=np.zeros(len(H)),
                            bounds=[(-1.0, 1.0)] * H.shape[1], method="highs")
    return Z @ cone.x


def well_posed(d: Design) -> tuple[set[int], dict[int, str]]:
    """Assumption 9 (iii) from the formulas: the owners whose tasks are well-posed in the
    hierarchy, and for every other owner why not.

    Positions only: a norm predicate reads them, and the law's terms (f, g, Lambda) are
    bounded on a bounded set of positions (an omni robot's heading enters g through a
    rotation only). A task is well-posed when the positions of the agents its law moves
    (its known agents) are bounded wherever every predicate of it holds (``
    _recession_direction``), given the agents already shown bounded: those its cluster
    mates' well-posed tasks bound (the proof of Theorem 2 keeps every funnel of a cluster
    at once, Step A), and the agents it reads through estimates, bounded by their own
    funnels downstream (Step C and Remark 9). A goal region |p_i - c|^2 <= r^2 (or an
    anchor, Remark 9's psi^Bound) bounds p_i; a pair conjunct |p_i - p_j - d|^2 <= r^2
    bounds p_i once p_j is bounded; linear predicates bound only as a polytope does (a
    box, a triangle), ">=" norm predicates (avoidance) never, and a linear predicate that
    reads a non-position component bounds no position. No speed disk enters: a robot
    that may drift off with its partner is not bounded by how fast it drifts.
    """
    shown: set[int] = set()      # agents whose positions are bounded
    done: set[int] = set()       # owners whose tasks are well-posed
    changed = True
    while changed:
        changed = False
        for i, task in sorted(d.tasks.items()):
            if i in done or not set(task.estimated) <= shown:
                continue
            free = [a for a in task.known if a not in shown]
            if _direction(task, free) is None:
                done.add(i)
                shown |= set(task.known)
                changed = True
    why = {}
    for i, task in sorted(d.tasks.items()):
        if i in done:
            continue
        loose = sorted(set(task.estimated) - shown)
        if loose:
            why[i] = (f"phi_{i} reads agent(s) {loose} through estimates, and no well-posed "
                      "task bounds where they go: give them a goal region")
            continue
        free = [a for a in task.known if a not in shown]
        v = _direction(task, free)
        assert v is not None  # the loop above took every task without one
        moving = [a for n, a in enumerate(free) if np.linalg.norm(v[2 * n: 2 * n + 2]) > 1e-9]
        move = ", ".join(f"p{a} along ({v[2 * n]:+.2g}, {v[2 * n + 1]:+.2g})"
                         for n, a in enumerate(free) if a in moving)
        why[i] = (f"phi_{i}'s superlevel set is unbounded: every predicate of it keeps its "
                  f"value as {move} go on without end, so agent(s) {moving} may drift off "
                  "while its "
                  f"funnel holds. Add a goal region |p{i} - c|^2 <= C^2 to phi_{i} (Remark 9's "
                  "psi^Bound), or tie it by pair tasks to an agent that is bounded. The design "
                  "does not add one to a task as written: its centre and C are the task's "
                  "choice (a small C can break its feasibility, a large one bounds only on "
                  "paper), so it refuses instead")
    return done, why


def _direction(task, free: list[int]) -> np.ndarray | None:
    """A recession direction of the task's superlevel set in the positions of ``free``
    (the other agents held: bounded), or None if there is none."""
    col = {a: 2 * n for n, a in enumerate(free)}
    k = 2 * len(free)
    if k == 0:
        return None
    equal, above = [], []
    for c in task.conjuncts:
        kind, base = predicate_kind(c.predicate)
        if kind == "upper" and isinstance(base, stl.NormPredicate):
            for axis in (0, 1):
                row = np.zeros(k)
                for a, sign in zip(base.agents, (1.0, -1.0)):
                    if a in col:
                        row[col[a] + axis] = sign
                if row.any():
                    equal.append(row)
        elif isinstance(base, stl.LinearPredicate):
            if any(comp not in (0, 1) for _, comp, _ in base.terms):
                continue  # a free non-position component satisfies it for every position
            sign = -1.0 if isinstance(c.predicate, stl.Not) else 1.0
            row = np.zeros(k)
            for a, comp, coeff in base.terms:
                if a in col:
                    row[col[a] + comp] += sign * coeff
            if row.any():
                above.append(row)
    return _recession_direction(equal, above, k)


AUTHORITY = "input authority: |u| <= u_max lifts rho as fast as the lower edge rises"


def input_authority_checks(d: Design, grid: np.ndarray) -> list[Check]:
    """Beyond the paper: with an actuator bound ``u_max``, can the saturated law keep each
    task above its funnel's lower edge L(t) = rho_max - Gamma_bar(t) against the drift?

    Theorem 2's law is unbounded; saturated, it keeps its direction g^T grad rho, so at the
    edge (where it saturates) rho rises at least |grad_p rho| (s u_max - w), with s the
    least singular value of g's position rows and w the drift bound (disturbance and
    coupling, ``records.free_speed``). rho (the smooth conjunction) is concave, so
    |grad rho(p)| >= (rho_opt - rho(p)) / |p - p*|, and p, p* lie in {rho >= L}, inside
    every own goal disk |p - c|^2 <= r^2 - L: |p - p*| <= 2 min sqrt(r^2 - L) (for one
    goal disk alone, |grad rho| = 2 sqrt(r^2 - L) at the edge, exactly). The task holds
    its edge if that slope times (s u_max - w) is at least L'(t) for all t: a sufficient
    condition, in continuous time, conservative where the edge is still far below rho.
    It is shown for a task that moves its owner alone (no cluster mates, no estimates,
    concave predicates on positions, one own goal region at least); for any other, with
    u_max set, it is not shown: a caveat.
    """
    s = d.scenario
    u_max = s.u_max
    assert u_max is not None  # check_design asks only then
    model = dynamics.SwarmModel.build(s.agents, s.coupling)
    checks = []
    for i, task in sorted(d.tasks.items()):
        mates = [o for o, other in d.tasks.items() if o != i and i in other.known]
        goals = [c for c in task.conjuncts if c.kind == "upper"
                 and isinstance(c.predicate, stl.NormPredicate) and c.predicate.agents == (i,)]
        positions_only = all(not isinstance(c.predicate, stl.LinearPredicate)
                             or all(k in (0, 1) for _, k, _ in c.predicate.terms)
                             for c in task.conjuncts)
        why = ("it reads other agents" if task.known != (i,) or task.estimated else
               f"agent(s) {mates} move it too" if mates else
               "it has a '>=' (avoidance) predicate" if any(c.kind == "lower"
                                                           for c in task.conjuncts) else
               "a predicate reads a state other than the position" if not positions_only else
               "no goal region of its own bounds where it goes" if not goals else "")
        label = f"phi_{i}"
        if why:
            checks.append(Check(AUTHORITY, label, 1.0, caveat=(
                f"input authority not shown: {why}; with u_max = {u_max:g}, Theorem 2's "
                "unbounded law is saturated, and the design shows the funnel reachable only "
                "for a task that moves its owner alone toward a goal region")))
            continue
        row = model.row(i)
        C = model.C[row][:2, : s.agent(i).n]
        authority = float(np.sqrt(max(np.linalg.eigvalsh(C @ C.T)[0], 0.0))) * u_max
        drift = records.free_speed(d, i)
        L = task.rho_max - _gamma_bar(d.Gamma(i, grid), d.eta)
        rise = np.gradient(L, grid)
        room = np.sqrt(np.maximum(np.min([c.r ** 2 - L for c in goals], axis=0), 1e-300))
        if len(task.conjuncts) == 1:
            slope = 2.0 * room  # one goal disk: |grad rho| = 2 |p - c| exactly, at the edge
        else:
            slope = (task.rho_opt - L) / (2.0 * room)  # the concavity bound above
        rise = np.maximum(rise, 0.0)
        slack = slope * (authority - drift) - rise
        worst = int(np.argmin(slack))
        needed = (drift + float(np.max(rise / slope))) / (authority / u_max)
        checks.append(Check(AUTHORITY, label, float(slack[worst]), (
            f"worst at t={grid[worst]:.3f}: rho can rise {slope[worst] * (authority - drift):.4g}"
            f"/s at the edge, which rises {rise[worst]:.4g}/s; s u_max = {authority:.3g} m/s "
            f"against a drift of {drift:.3g} m/s; holds for u_max >= {needed:.3g}")))
    return checks


def initial_disagreement(d: Design, target: int, x0) -> np.ndarray:
    """xi_target^j(0) for every estimator j, from the definition eq. (10)."""
    mats = d.matrices[target]
    comm = d.scenario.comm_graph()
    out = []
    for j in mats.order:
        peers, h = graphs.disagreement_sources(comm, target, j, d.k, d.scenario.relay)
        own = d.initial_estimates[(j, target)]
        xi = sum((own - d.initial_estimates[(l, target)] for l in peers), np.zeros_like(own))
        out.append(xi + h * (own - x0[target]))
    return np.array(out)


def admissible_ratios(d: Design, initial: bool = False) -> dict[int, float]:
    """Per target: the uniform rho eq. (14) admits over the one eq. (15) admits (Prop. 1: >= 1).

    Both at t = 0: eq. (14) admits min_j delta_j / rowsum_j, eq. (15) admits
    lambda_min(M) min_j delta_j / sqrt(eta_i) per component. With the designed delta(0)
    (the default), delta is already fitted to eq. (14) with equality, which favours it;
    ``initial=True`` takes the undesigned uniform delta(0) = DesignSpec.delta0 instead.
    """
    out = {}
    for target, mats in d.matrices.items():
        if not mats.order:
            continue
        if initial:
            delta = np.full(len(mats.order), d.scenario.design.delta0)
        else:
            delta = np.array([d.bounds[(j, target)].delta.v0 for j in mats.order])
        comp = float(np.min(delta / np.abs(mats.M_inv).sum(axis=1)))
        norm = mats.min_eigenvalue() * float(delta.min()) / math.sqrt(len(mats.order))
        out[target] = comp / norm
    return out


def norm_constraint_holds(mats: graphs.KhopMatrices, rho: np.ndarray, delta: np.ndarray) -> bool:
    """eq. (15): ||rho|| <= lambda_min(M_i) min_j delta_j."""
    return bool(np.linalg.norm(rho) <= mats.min_eigenvalue() * float(np.min(delta)))


def componentwise_constraint_holds(mats: graphs.KhopMatrices, rho: np.ndarray,
                                   delta: np.ndarray) -> bool:
    """eq. (14): sum_r |(M_i^-1)_{j,r}| rho_r <= delta_j for every j."""
    return bool(np.all(np.abs(mats.M_inv) @ rho <= delta * (1 + 1e-12)))
