"""Robustness over a sampled trace: the non-temporal robustness at every sample and the
temporal operators' robustness (G, F, F G) at a time."""

from __future__ import annotations

from collections.abc import Mapping
from functools import singledispatch

import numpy as np

from ..errors import StlError

from .semantics import _eta, _evaluate, _require_non_temporal, _smooth_min_axis0, _state
from .syntax import (agents_of, Always, Eventually, EventuallyAlways, predicates_of,
                     WINDOW_TOLERANCE, _real, _TEMPORAL)

# --------------------------------------------------------------------------------------
# Monitoring a sampled trace
# --------------------------------------------------------------------------------------


def _times(times) -> np.ndarray:
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size == 0:
        raise StlError(f"times must be a non-empty 1-D array, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        raise StlError("times must be finite")
    return times


def robustness_trace(
    psi, times: np.ndarray, trace: Mapping[int, np.ndarray], eta: float | None = None
) -> np.ndarray:
    """Robustness of psi at every sample of a trace.

    Parameters
    ----------
    psi : non-temporal formula
    times : ndarray, shape (T,)
        Sample times.
    trace : Mapping[int, ndarray]
        ``trace[i]``, shape ``(T, n_i)``: agent ``i``'s state at each sample.
    eta : float, optional
        Use the smooth robustness with this sharpness instead of the exact one.

    Returns
    -------
    ndarray, shape (T,)
    """
    _require_non_temporal(psi, "robustness_trace")
    if eta is not None:
        eta = _eta(eta)
    times = _times(times)
    preds = predicates_of(psi)
    if not preds:
        return np.full(times.shape, np.inf)
    states = {}
    for agent in agents_of(psi):
        x = _state(trace, agent, 2)
        if x.shape[0] != times.shape[0]:
            raise StlError(
                f"trace of agent {agent} has {x.shape[0]} samples, times has {times.shape[0]}"
            )
        states[agent] = x
    values = np.stack([np.broadcast_to(_evaluate(p, states), times.shape) for p in preds])
    if eta is None or len(preds) == 1:
        return values.min(axis=0)
    return _smooth_min_axis0(values, eta)


def _sample_range(times: np.ndarray, start: float, end: float, label: str) -> tuple[int, int]:
    lo = int(np.searchsorted(times, start - WINDOW_TOLERANCE, side="left"))
    hi = int(np.searchsorted(times, end + WINDOW_TOLERANCE, side="right"))
    if hi <= lo:
        raise StlError(
            f"no sample of the trace falls in the window [{start!r}, {end!r}] of {label}"
        )
    return lo, hi


def temporal_robustness(
    phi,
    times: np.ndarray,
    trace: Mapping[int, np.ndarray],
    t: float = 0.0,
    eta: float | None = None,
) -> float:
    """Robustness of a temporal formula at time t over a sampled trace.

    The robust semantics of the paper with the max/min over ``[t + a, t + b]`` taken
    over the samples that fall in it (edges widened by ``WINDOW_TOLERANCE``).  Only the
    samples are seen: a window that runs past the end of the trace is judged on the
    samples it holds.

    Parameters
    ----------
    phi : Always, Eventually or EventuallyAlways
    times : ndarray, shape (T,)
        Sample times, strictly increasing.
    trace : Mapping[int, ndarray]
        ``trace[i]``, shape ``(T, n_i)``.
    t : float
        Time at which the formula is evaluated.
    eta : float, optional
        Smooth robustness of psi with this sharpness instead of the exact one.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        If no sample falls in a window (naming it), or the times are not increasing.
    """
    if not isinstance(phi, _TEMPORAL):
        raise TypeError(f"temporal_robustness takes G, F or F G formulas, got {phi!r}")
    t = _real(t, "t")
    times = _times(times)
    if np.any(np.diff(times) <= 0.0):
        raise StlError("times must be strictly increasing")
    rho = robustness_trace(phi.psi, times, trace, eta)
    return _over_window(phi, times, rho, t)


@singledispatch
def _over_window(phi, times: np.ndarray, rho: np.ndarray, t: float) -> float:
    """The temporal operator's robustness at t from psi's robustness ``rho`` at every
    sample; one rule per operator, registered below."""
    raise TypeError(f"temporal_robustness takes G, F or F G formulas, got {phi!r}")


@_over_window.register
def _(phi: Always, times, rho, t) -> float:
    lo, hi = _sample_range(times, t + phi.a, t + phi.b, f"G[{phi.a!r}, {phi.b!r}]")
    return float(np.min(rho[lo:hi]))


@_over_window.register
def _(phi: Eventually, times, rho, t) -> float:
    lo, hi = _sample_range(times, t + phi.a, t + phi.b, f"F[{phi.a!r}, {phi.b!r}]")
    return float(np.max(rho[lo:hi]))


@_over_window.register
def _(phi: EventuallyAlways, times, rho, t) -> float:
    lo, hi = _sample_range(times, t + phi.a, t + phi.b, f"F[{phi.a!r}, {phi.b!r}]")
    t1 = times[lo:hi]
    inner_lo = np.searchsorted(times, t1 + phi.c - WINDOW_TOLERANCE, side="left")
    inner_hi = np.searchsorted(times, t1 + phi.d + WINDOW_TOLERANCE, side="right")
    empty = np.flatnonzero(inner_hi <= inner_lo)
    if empty.size:
        first = t1[empty[0]]
        raise StlError(
            f"no sample of the trace falls in the window [{first + phi.c!r}, {first + phi.d!r}] "
            f"of G[{phi.c!r}, {phi.d!r}] at t1 = {first!r}"
        )
    # One reduceat over interleaved (start, end) pairs gives every inner-window minimum
    # without a Python loop; the padding keeps an end index equal to T in range, and the
    # odd slots (between windows) are discarded.
    padded = np.append(rho, np.inf)
    bounds = np.empty(2 * t1.size, dtype=np.intp)
    bounds[0::2] = inner_lo
    bounds[1::2] = inner_hi
    inner_min = np.minimum.reduceat(padded, bounds)[0::2]
    return float(np.max(inner_min))
