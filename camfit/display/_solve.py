"""The display fits on camfit's engine (``camfit.numerics.least_squares``): Levenberg–Marquardt on the
alignments' pixel residuals, robust losses as the residuals' scaling (‖r̃‖² = ρ(‖r‖²), ``_model.robust_scaled``).

- A unit ("dlt", "frustum") is one problem: its eye θ (11 or 10 numbers) is the one pose block, the shared
  block is empty; the units are vmapped, each with its own damping and convergence.
- The screen model is the bundle-adjustment structure itself: each unit's eye centre (3) is a pose block, the
  screens' rows (8 per eye name; none when held fixed) the shared block, solved by the Schur complement over
  the eye centres. A unit's rows are its N alignments (padded with weight 0) and one prior row
  ``prior·Rᵀ(e − c)`` (zero without a prior): N + 1 rows of 3 numbers (the pixel rows' third is 0) per pose.

Rotations are tangent increments δ on the start's reference quaternions, R = R_ref·Exp(δ) (no recentring:
the display fits start within a few degrees of their optimum).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ..numerics import least_squares
from . import _model as dm

MAX_STEPS = 200
TOL = 1e-10       # ``step_small``'s: every step component below TOL·(1 + |θ|)


class Solved(NamedTuple):
    theta: Float[Array, "*b p"]
    converged: Bool[Array, "*b"]
    steps: Int[Array, "*b"]


@functools.lru_cache(maxsize=64)
def unit_solve_fn(image_size, skew: bool):
    """``(θ₀ (U, p), q_ref (U, 4), X (U, N, 3), uv (U, N, 2), w (U, N), loss_code, scale) -> Solved`` per unit."""

    def f_obs(theta, glob, ref, d):
        qref, loss_code, scale = ref
        return dm.unit_alignment_residual(theta, qref, d[0], d[1], loss_code, scale, image_size, skew)

    def one(theta0, qref, X, uv, w, loss_code, scale):
        N = X.shape[0]
        out = least_squares(f_obs, theta0[None], jnp.zeros((0,), theta0.dtype), (qref, loss_code, scale), (X, uv),
                            jnp.zeros((N,), jnp.int32), n_poses=1, weights=w, max_steps=MAX_STEPS, tol=TOL, block=N)
        return Solved(out.pose[0], out.converged, out.steps)

    return jax.jit(jax.vmap(one, in_axes=(0, 0, 0, 0, 0, None, None)))


def _screen_row(position, glob, ref, d, image_size, n_screens, fixed):
    """One row of the screen model (3,): an alignment's robust-scaled pixel residual and a 0, or the prior row."""
    screens_fixed, qrefs, anchors, loss_code, scale = ref
    screens = screens_fixed if fixed else glob.reshape(n_screens, 8)
    s = d["screen"][None]
    cam = dm.screen_cameras(screens, qrefs, anchors, position[None], s, image_size)
    r = dm.robust_scaled(dm.pixels_of(cam.P[0], d["X"][None])[0] - d["uv"], loss_code, scale)
    prior = dm.eye_prior_rows(screens, qrefs, position[None], s, d["prior"][None], d["centre"][None])[0]
    return jnp.where(d["is_prior"], prior, jnp.concatenate([r, jnp.zeros((1,), r.dtype)]))


def _screen_rows(d: dm.ScreenData):
    """The screen fit's observations, unit by unit (N alignments, then the prior row): (data, obs_pose, weights)."""
    U, N = d.w.shape
    rep = lambda a: jnp.repeat(a, N + 1, 0)  # noqa: E731 - a unit's value on each of its rows
    X = jnp.concatenate([d.X, d.X[:, :1]], 1).reshape(-1, 3)
    uv = jnp.concatenate([d.uv, d.uv[:, :1]], 1).reshape(-1, 2)
    is_prior = jnp.tile(jnp.arange(N + 1) == N, U)
    w = jnp.concatenate([d.w, jnp.ones((U, 1), d.w.dtype)], 1).reshape(-1)
    data = dict(X=X, uv=uv, screen=rep(d.unit_screen[:, None])[:, 0], prior=rep(d.prior), centre=rep(d.centre),
                is_prior=is_prior)
    return data, jnp.repeat(jnp.arange(U, dtype=jnp.int32), N + 1), w


@functools.lru_cache(maxsize=64)
def screen_solve_fn(image_size, n_screens: int, fixed: bool):
    """``(θ₀, ScreenData, loss_code, scale) -> Solved`` (θ: the screen rows unless ``fixed``, then the centres)."""
    f_obs = functools.partial(_screen_row, image_size=image_size, n_screens=n_screens, fixed=fixed)

    def solve(theta0, d: dm.ScreenData, loss_code, scale):
        U, N = d.w.shape
        rows, positions = dm.split_screen(theta0, n_screens, fixed, d.screens)
        glob0 = jnp.zeros((0,), theta0.dtype) if fixed else rows.reshape(-1)
        data, obs_pose, w = _screen_rows(d)
        out = least_squares(f_obs, positions, glob0, (d.screens, d.qrefs, d.anchors, loss_code, scale), data,
                            obs_pose, n_poses=U, weights=w, max_steps=MAX_STEPS, tol=TOL, block=N + 1)
        return Solved(jnp.concatenate([out.glob, out.pose.reshape(-1)]), out.converged, out.steps)

    return jax.jit(solve)
