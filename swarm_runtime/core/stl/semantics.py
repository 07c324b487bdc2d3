"""Robust semantics of non-temporal formulas at one time: predicate values and gradients,
the exact robustness (min over conjuncts) and the smooth one (the paper's log-sum-exp
under-approximation) with its gradient."""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import singledispatch

import numpy as np

from ..errors import StlError

from .syntax import (agents_of, LinearPredicate, NormPredicate, Not, predicates_of,
                     _NON_TEMPORAL, _predicate_agents, _PREDICATES, _real, _TEMPORAL)

# --------------------------------------------------------------------------------------
# Predicate functions and their gradients
# --------------------------------------------------------------------------------------


def _state(states: Mapping, agent: int, ndim: int) -> np.ndarray:
    try:
        x = states[agent]
    except KeyError:
        raise KeyError(f"no state given for agent {agent}") from None
    x = np.asarray(x, dtype=float)
    if x.ndim != ndim:
        shape = "(n,)" if ndim == 1 else "(len(times), n)"
        raise StlError(f"state of agent {agent} must have shape {shape}, got {x.shape}")
    return x


@singledispatch
def _evaluate(pred, states: Mapping[int, np.ndarray]):
    """P over states of shape (n_i,) or, for a trace, (T, n_i); returns shape () or (T,).

    One rule per predicate type, registered below (dispatch on the node's type)."""
    raise TypeError(f"not a predicate: {pred!r}")


@_evaluate.register
def _(pred: Not, states):
    return -_evaluate(pred.predicate, states)


@_evaluate.register
def _(pred: NormPredicate, states):
    e = _position(states, pred.agents[0]) - np.asarray(pred.offset)
    if len(pred.agents) == 2:
        e = e - _position(states, pred.agents[1])
    q = np.sum(e * e, axis=-1)
    return pred.bound - q if pred.upper else q - pred.bound


@_evaluate.register
def _(pred: LinearPredicate, states):
    total = pred.const
    for agent, k, coeff in pred.terms:
        total = total + coeff * _component(states, agent, k)
    return total


def _position(states, agent):
    x = states[agent]
    if x.shape[-1] < 2:
        raise StlError(
            f"state of agent {agent} has {x.shape[-1]} component(s); a position needs 2"
        )
    return x[..., :2]


def _component(states, agent, k):
    x = states[agent]
    if k >= x.shape[-1]:
        raise StlError(
            f"state of agent {agent} has {x.shape[-1]} component(s); "
            f"the predicate reads x{agent}[{k}]"
        )
    return x[..., k]


def _require_predicate(pred) -> None:
    if not isinstance(pred, _PREDICATES):
        raise TypeError(
            f"expected a predicate (NormPredicate, LinearPredicate or Not), got {pred!r}"
        )


def predicate_value(pred, states: Mapping[int, np.ndarray]) -> float:
    """Predicate function P at one instant.

    Parameters
    ----------
    pred : NormPredicate, LinearPredicate or Not
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``, of at least every agent the predicate reads.

    Returns
    -------
    float
    """
    _require_predicate(pred)
    local = {a: _state(states, a, 1) for a in _predicate_agents(pred)}
    return float(_evaluate(pred, local))


def predicate_gradient(pred, states: Mapping[int, np.ndarray]) -> dict[int, np.ndarray]:
    """Gradient of P with respect to the full state of each agent it reads.

    Parameters
    ----------
    pred : NormPredicate, LinearPredicate or Not
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``.

    Returns
    -------
    dict[int, ndarray]
        ``dP/dx_i``, shape ``(n_i,)``, for each agent ``i`` of the predicate; components
        beyond the position are zero for a norm predicate.
    """
    _require_predicate(pred)
    sign = 1.0
    if isinstance(pred, Not):
        sign, pred = -1.0, pred.predicate
    local = {a: _state(states, a, 1) for a in _predicate_agents(pred)}
    grads = {a: np.zeros(x.shape[0]) for a, x in local.items()}
    _add_gradient(pred, local, sign, grads)
    return grads


@singledispatch
def _add_gradient(pred, local, sign: float, grads) -> None:
    """Add sign * dP/dx_i into ``grads[i]``; one rule per predicate type."""
    raise TypeError(f"not a predicate: {pred!r}")


@_add_gradient.register
def _(pred: NormPredicate, local, sign, grads):
    e = _position(local, pred.agents[0]) - np.asarray(pred.offset)
    if len(pred.agents) == 2:
        e = e - _position(local, pred.agents[1])
    # dq/dp_a = 2e, dq/dp_b = -2e; P = bound - q flips the sign.
    dq = 2.0 * e * (-sign if pred.upper else sign)
    grads[pred.agents[0]][:2] = dq
    if len(pred.agents) == 2:
        grads[pred.agents[1]][:2] = -dq


@_add_gradient.register
def _(pred: LinearPredicate, local, sign, grads):
    for agent, k, coeff in pred.terms:
        _component(local, agent, k)
        grads[agent][k] += sign * coeff


# --------------------------------------------------------------------------------------
# Robustness of psi
# --------------------------------------------------------------------------------------


def _eta(eta) -> float:
    eta = _real(eta, "eta")
    if eta <= 0.0:
        raise StlError(f"eta must be > 0, got {eta!r}")
    return eta


def _require_non_temporal(psi, name: str) -> None:
    if isinstance(psi, _TEMPORAL):
        raise TypeError(
            f"{name} takes a non-temporal formula psi; use temporal_robustness for {psi!r}"
        )
    if not isinstance(psi, _NON_TEMPORAL):
        raise TypeError(f"not an STL formula: {psi!r}")


def _smooth_min_axis0(values: np.ndarray, eta: float) -> np.ndarray:
    m = np.min(values, axis=0)
    finite = np.isfinite(m)
    # Subtracting the minimum keeps every exponent <= 0: no overflow, and the minimal
    # entry contributes exactly 1, so the result never exceeds the exact minimum.
    shift = np.where(finite, m, 0.0)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        total = np.sum(np.exp(-eta * (values - shift)), axis=0)
        smooth = shift - np.log(total) / eta
    return np.where(finite, smooth, m)


def _values_1d(values, name: str) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.size == 0:
        raise StlError(f"{name} needs a non-empty 1-D array of values, got shape {values.shape}")
    return values


def smooth_min(values: np.ndarray, eta: float) -> float:
    """Smooth minimum ``-1/eta ln(sum_j exp(-eta v_j))`` (the paper's smooth minimum
    among modified robustness / funnels).

    Parameters
    ----------
    values : ndarray, shape (z,)
    eta : float
        Sharpness, > 0.

    Returns
    -------
    float
        At most ``min(values)`` and at least ``min(values) - ln(z)/eta``; equal to the
        value itself when ``z == 1``.
    """
    values = _values_1d(values, "smooth_min")
    return float(_smooth_min_axis0(values[:, None], _eta(eta))[0])


def softmin_weights(values: np.ndarray, eta: float) -> np.ndarray:
    """Derivative of :func:`smooth_min` with respect to each value.

    Parameters
    ----------
    values : ndarray, shape (z,)
    eta : float
        Sharpness, > 0.

    Returns
    -------
    ndarray, shape (z,)
        ``exp(-eta v_j) / sum_k exp(-eta v_k)``: non-negative, sums to 1.
    """
    values = _values_1d(values, "softmin_weights")
    eta = _eta(eta)
    m = np.min(values)
    if not np.isfinite(m):
        # All +inf, or some -inf: the limit shares the weight among the minimal entries.
        at_min = (values == m).astype(float)
        return at_min / np.sum(at_min)
    z = np.exp(-eta * (values - m))
    return z / np.sum(z)


def robustness(psi, states: Mapping[int, np.ndarray]) -> float:
    """Exact robustness rho^psi: min over conjuncts, -P under negation, +inf for true.

    Parameters
    ----------
    psi : non-temporal formula
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``, of every agent in ``agents_of(psi)``.

    Returns
    -------
    float

    Examples
    --------
    The case study's phi_1 asks robot 1 to be within sqrt(7.05) m of (0, 2); at (0, 1)
    it is 1 m away, so rho = 7.05 - 1 = 6.05:

    >>> from swarm_runtime.core import stl
    >>> phi = stl.parse("G[4,5](|p1 - [0, 2]|^2 <= 7.05)")
    >>> round(robustness(phi.psi, {1: np.array([0.0, 1.0, 0.0])}), 6)
    6.05
    """
    _require_non_temporal(psi, "robustness")
    values = [predicate_value(p, states) for p in predicates_of(psi)]
    return min(values) if values else math.inf


def smooth_robustness(psi, states: Mapping[int, np.ndarray], eta: float) -> float:
    """Smooth robustness bar-rho^psi: :func:`smooth_min` over the flattened conjuncts.

    Parameters
    ----------
    psi : non-temporal formula
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``.
    eta : float
        Sharpness, > 0.

    Returns
    -------
    float
        The predicate value itself for a single conjunct; +inf when every conjunct is
        ``true``.
    """
    _require_non_temporal(psi, "smooth_robustness")
    eta = _eta(eta)
    values = [predicate_value(p, states) for p in predicates_of(psi)]
    if not values:
        return math.inf
    if len(values) == 1:
        return values[0]
    return smooth_min(np.array(values), eta)


def robustness_gradient(
    psi, states: Mapping[int, np.ndarray], eta: float | None = None
) -> dict[int, np.ndarray]:
    """Gradient of the robustness of psi with respect to each agent's state.

    Parameters
    ----------
    psi : non-temporal formula
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``.
    eta : float, optional
        With it, the gradient of :func:`smooth_robustness` (softmin weights times the
        predicate gradients); without it, that of :func:`robustness`, i.e. of the
        minimal conjunct (the first one on a tie).

    Returns
    -------
    dict[int, ndarray]
        ``d rho / d x_i``, shape ``(n_i,)``, for every ``i`` in ``agents_of(psi)``
        (zeros for an agent that the active conjunct does not read).
    """
    _require_non_temporal(psi, "robustness_gradient")
    if eta is not None:
        eta = _eta(eta)
    grads = {a: np.zeros(_state(states, a, 1).shape[0]) for a in sorted(agents_of(psi))}
    preds = predicates_of(psi)
    if not preds:
        return grads
    values = np.array([predicate_value(p, states) for p in preds])
    if eta is None:
        weights = np.zeros(len(preds))
        weights[int(np.argmin(values))] = 1.0
    else:
        weights = softmin_weights(values, eta)
    for weight, pred in zip(weights, preds):
        if weight == 0.0:
            continue
        for agent, g in predicate_gradient(pred, states).items():
            grads[agent] += weight * g
    return grads
