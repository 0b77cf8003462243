"""The per-unit models, "dlt" (SPAAM's 3×4 matrix, 11 dof) and "frustum" (the chapter's eye, 10 dof): a linear
start per unit (SPAAM's DLT, with the mirror test of the pixel convention), then the geometric fit on camfit's
engine (``_solve.unit_solve_fn``); the screen model's start reuses both."""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from ..numerics import NEAR_PLANAR, planarity
from . import _model as dm
from . import _solve
from ._alignments import Unit, bucket, check_count, check_spread, mirror_error, pad_units
from ._formats import make_eye
from ._statistics import EyesFit, keep_rows, rms, stats

MIN_ALIGNMENTS = 6            # SPAAM's DLT, the linear start of both models: 11 unknowns, 2 equations per alignment
MIRROR_MIN_ALIGNMENTS = 8     # the mirror test needs 2N − 11 ≥ 5 spare equations


class UnitStarts(NamedTuple):
    """The linear starts of the units, padded to ``n_padded`` (a power of two: fewer compilations)."""

    P: np.ndarray                 # (Ub, 3, 4) the DLT
    theta: np.ndarray             # (Ub, 11) its eye, dm.UNIT_NAMES
    qref: np.ndarray              # (Ub, 4)
    X: np.ndarray                 # (Ub, N, 3)
    uv: np.ndarray                # (Ub, N, 2)
    w: np.ndarray                 # (Ub, N)
    n_padded: int


def unit_starts(units: list[Unit], size, convention: str, robust: bool, warnings: list) -> UnitStarts:
    """Per-unit linear starts (padded, vmapped), after the mirror test.

    ``robust``: of SPAAM's plain DLT and the Cauchy-reweighted one, the start that puts the points in front of
    the eye with the smaller median pixel error; else the plain DLT. A start with the points behind the eye
    whose upside-down image fits a proper camera means the wrong pixel convention (tested from 8 alignments).
    """
    for u in units:
        check_spread(u)
    Ub = bucket(len(units), 1)
    X, uv, w = pad_units(units, Ub)
    st = jax.tree.map(np.asarray, dm.unit_start_fn(size)(X, uv, w))
    plain, rob = st.plain, st.robust
    use_rob = np.zeros(Ub, bool)
    if robust:
        ok_p, ok_r = plain.median_depth > 0, rob.median_depth > 0
        use_rob = ok_r & (~ok_p | (rob.median_error < plain.median_error))
    pick = jax.tree.map(lambda a, b: np.where(use_rob.reshape((-1,) + (1,) * (a.ndim - 1)), b, a), plain, rob)
    for k, u in enumerate(units):
        if not np.all(np.isfinite(pick.theta[k])):
            raise ValueError(f"argument `{u.name}`: the alignments do not determine a projection (the DLT is singular).")
        if pick.median_depth[k] < 0:
            # With fewer alignments a 3×4 fits noise in either orientation, and the test means nothing.
            if st.flipped_depth[k] > 0 and len(u.X) >= MIRROR_MIN_ALIGNMENTS:
                # Near one plane the DLT's depth is noise, and so is its mirror image's: no evidence either way.
                if planarity(u.X)[1] < NEAR_PLANAR:
                    raise ValueError(f"argument `{u.name}`: the points lie nearly on one plane; depth is barely "
                                     "determined (align points at several depths).")
                raise mirror_error(u, convention)
            warnings.append(f"{u.name}: the linear start puts the points behind the eye (too few or too noisy "
                            "alignments for a 3×4 matrix).")
    return UnitStarts(pick.P, pick.theta, pick.qref, X, uv, w, Ub)


def solve_units(start: UnitStarts, size, skew: bool, loss: str, scale: float) -> _solve.Solved:
    """The geometric fit of every unit from its start (numpy arrays, padded)."""
    p = 11 if skew else 10
    out = _solve.unit_solve_fn(size, skew)(start.theta[:, :p], start.qref, start.X, start.uv, start.w,
                                           dm.LOSS_CODES[loss], scale)
    return jax.tree.map(np.asarray, out)


def fit_units(units: list[Unit], size, convention: str, model: str, loss: str, scale: float,
              refine: bool) -> EyesFit:
    """Models "dlt" and "frustum": every unit on its own (``refine=False`` with "dlt": the algebraic DLT)."""
    why = ("11 unknowns of a 3×4 matrix, 2 equations per alignment" if model == "dlt" else
           "its linear start is SPAAM's DLT: 11 unknowns, 2 equations per alignment")
    for u in units:
        check_count(u, MIN_ALIGNMENTS, model, why)
    skew, algebraic = model == "dlt", model == "dlt" and not refine
    p = 11 if skew else 10
    warnings = []
    start = unit_starts(units, size, convention, not algebraic, warnings)
    if algebraic:
        sol = _solve.Solved(start.theta[:, :p], np.ones(start.n_padded, bool), np.zeros(start.n_padded, int))
    else:
        sol = solve_units(start, size, skew, loss, scale)
    out = jax.tree.map(np.asarray, dm.unit_outputs_fn(size, skew)(sol.theta, start.qref, start.X, start.uv,
                                                                  start.w))
    eyes, rank, unident, combos, covs = [], 0, [], [], []
    for k, u in enumerate(units):
        P, res = out.camera.P[k], out.residuals[k, :len(u.X)]
        if algebraic:   # the DLT itself (its decomposition is θ₀)
            P = start.P[k]
            h = u.X @ P[:, :3].T + P[:, 3]
            res = h[:, :2] / h[:, 2:3] - u.uv
        st = stats(out.jacobian[k], out.residuals[k].reshape(-1), dm.UNIT_NAMES[:p],
                   keep_rows(out.residuals[k], start.w[k], loss, scale))
        rank += st.rank
        unident += [f"{u.name}.{s}" for s in st.unidentifiable]
        combos += [{f"{u.name}.{a}": v for a, v in c.items()} for c in st.null_combinations]
        covs.append(st.cov[:3, :3])
        th = sol.theta[k]
        eyes.append(make_eye(P, out.camera.T_eye_head[k], out.camera.K[k], th[6:10], th[10] if skew else 0.0, np.nan,
                             size, convention, rms=rms(res), converged=bool(sol.converged[k]),
                             iterations=int(sol.steps[k]), stddev=st.stddev, residuals=res))

    def position_cov(i, j):   # the units are independent fits
        C = np.zeros((6, 6))
        C[:3, :3], C[3:, 3:] = covs[i], covs[j]
        return C

    return EyesFit(eyes, rank, p * len(units), unident, combos, warnings, position_cov, None)
