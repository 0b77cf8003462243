"""A robust loss for the joint calibrations by iteratively reweighted least squares: each round fits with the
weights ρ'(e²) of the last fit's corner errors (``numerics.irls_weights`` through ``_views.robust_weights``),
until the weights settle. The fast calibrations take per-corner weights, not a loss, so the loss lives here."""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from ._views import robust_weights

MAX_ROUNDS = 30      # reweighted fits at most (they settle in a handful on real boards)
WEIGHTS_TOL = 1e-6   # the weights have settled when none moved by more than this in a round


class ReweightedFit(NamedTuple):
    """What ``reweighted_fit`` returns: the last fit, the reweighted fits it took, and the weights it used."""

    result: object
    rounds: int
    weights: np.ndarray | None


def combined_errors(residuals: dict) -> np.ndarray:
    """One error per corner from its residual vectors {camera: (V, N, 2)}: the root mean square over the
    cameras of their error norms (a rig's corner is weighted by both images at once)."""
    return np.sqrt(np.mean([np.linalg.norm(r, axis=-1) ** 2 for r in residuals.values()], axis=0))


def reweighted_fit(fit_once: Callable, errors_of: Callable, loss: str, scale: float, *,
                   max_rounds: int = MAX_ROUNDS, tol: float = WEIGHTS_TOL) -> ReweightedFit:
    """``fit_once(weights)`` (None first: unweighted) refitted with ``robust_weights(errors_of(fit), loss,
    scale)`` until no weight moves by ``tol`` or ``max_rounds`` fits; "l2" is the first fit alone."""
    res = fit_once(None)
    if loss == "l2":
        return ReweightedFit(res, 0, None)
    w_old, w, rounds = None, None, 0
    for rounds in range(1, max_rounds + 1):
        w = robust_weights(errors_of(res), loss, scale)
        if w_old is not None and np.max(np.abs(w - w_old)) < tol:
            break
        res = fit_once(w)
        w_old = w
    return ReweightedFit(res, rounds, w)
