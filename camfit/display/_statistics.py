"""What a display fit reports besides its parameters: identifiability, covariance and standard deviations at the
optimum (as ``camfit.fit._result``), and the named result each model's fit hands ``calibrate_display``."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..fit._result import identifiability
from ..numerics import scaled_covariance

OUTLIER_FACTOR = 3.0      # robust losses: a point off by more than this × loss_scale counts as an outlier


class Stats(NamedTuple):
    rank: int
    unidentifiable: list           # parameter names
    null_combinations: list        # {name: coefficient} per null direction
    cov: np.ndarray                # (p, p)
    stddev: dict                   # name → float, None where not identifiable


class EyesFit(NamedTuple):
    """One model's fit of every unit, in the order of the units."""

    eyes: list                     # DisplayEye per unit
    rank: int
    n_free: int
    unidentifiable: list
    null_combinations: list
    warnings: list
    position_cov: Callable         # (i, j) → the 6 × 6 covariance of units i's and j's eye centres
    screens: dict | None           # DisplayScreen per eye name (model "screen")


def stats(J, r, names, keep_rows, sigma2=None) -> Stats:
    """``Stats`` of J at the optimum: σ²(JᵀJ)⁻¹, column-scaled, σ² = SSR/(m − rank) unless given."""
    Jk, rk = J[keep_rows], r[keep_rows]
    rank, unident, combos = identifiability(Jk, list(names))
    p = J.shape[1]
    dof = len(rk) - rank
    if sigma2 is None:
        sigma2 = float(np.sum(rk ** 2)) / dof if dof > 0 else float("nan")
    cov = scaled_covariance(Jk.T @ Jk, sigma2) if p else np.zeros((0, 0))
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    stddev = {n: (None if n in unident or not np.isfinite(sd[j]) else float(sd[j])) for j, n in enumerate(names)}
    return Stats(rank, unident, combos, cov, stddev)


def keep_rows(res, w, loss, scale):
    """Rows (2 per alignment) that count in σ² and JᵀJ: real alignments, and with a robust loss not the outliers."""
    e = np.linalg.norm(res, axis=-1)
    keep = w > 0
    if loss != "linear":
        keep &= e <= OUTLIER_FACTOR * scale
    return np.repeat(keep.reshape(-1), 2)


def rms(res) -> float:
    """The root mean square of a unit's pixel residuals (N, 2)."""
    return float(np.sqrt(np.mean(np.sum(res ** 2, -1))))
