"""Fit eye pose(s), IPD and frustum (and distortion) to observed 2D projections.

``fit(problem, model)`` runs the linear start, then nonlinear least squares in
tangent space (R = R_ref·Exp(δ), re-centred once at the solution), and returns
a ``FitResult`` with the parameters, status, residuals, covariance and an
identifiability report. ``fit_arrays`` is the pure core: a function of the
arrays only, so it jits, vmaps over many problems (``fit_batch``) and can be
differentiated (implicitly) with respect to the observations and the fixed
values.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._init import initial_theta
from ._model import Layout, build_layout, expand_values, residuals
from ._problem import FitModel, FitProblem, FitStructure
from ._result import FitResult, make_result
from ..geometry._quaternion import quat_exp, quat_multiply, quat_normalize
from ._solvers import canonical_solver, default_tol, solve_least_squares
from .._sharding import batch_layout, finish, per_device, place_batch


def given_values(layout: Layout, structure: FitStructure, model: FitModel):
    """θ-sized (values, initial-or-fixed mask) from the model's ``fixed``/``initial`` and near/far defaults."""
    vals = np.zeros(layout.size)
    mask = np.zeros(layout.size, bool)
    for row in layout.frustum:
        vals[row[4]], vals[row[5]] = model.near, model.far
        mask[row[4]] = mask[row[5]] = True
    for src, field in ((model.initial_dict, "initial"), (model.fixed_dict, "fixed")):
        for i, v in expand_values(layout.names, src, field).items():
            vals[i] = v
            mask[i] = True
    for row in layout.frustum:
        if vals[row[5]] >= vals[row[4]] or vals[row[4]] >= 0:
            raise ValueError("fields `near`/`far` must satisfy far < near < 0.")
    return vals, mask


def _recentre(theta, qref, layout: Layout):
    rot = np.array(layout.pose_rot)
    q = quat_normalize(quat_multiply(qref[:-1], quat_exp(theta[rot])))
    qref = qref.at[:-1].set(q)
    theta = theta.at[rot.reshape(-1)].set(0.0)
    if layout.rel_rot is not None:
        rr = np.array(layout.rel_rot)
        qref = qref.at[-1].set(quat_normalize(quat_multiply(qref[-1], quat_exp(theta[rr]))))
        theta = theta.at[rr].set(0.0)
    return theta, qref


def fit_arrays(points, pixels, depth, depth_mask, theta_given, *, structure: FitStructure, model: FitModel,
               solver: str = "optimistix.levenberg_marquardt", max_steps: int = 200, tol: float | None = None,
               given_mask: tuple | None = None):
    """The pure core of ``fit``: arrays in, arrays out.

    Returns ``(theta, qref, converged, steps, reason_code)``. ``theta_given``
    holds the fixed and initial values (θ-sized); which entries are fixed is
    static (the model). Differentiable in ``points``, ``pixels``, ``depth`` and
    ``theta_given`` by implicit differentiation.
    """
    layout = build_layout(structure, model)
    free = layout.free_index
    gmask = np.asarray(given_mask if given_mask is not None else np.zeros(layout.size, bool))
    tol = default_tol(pixels.dtype) if tol is None else tol
    if depth is None:
        depth = jnp.zeros(structure.n_obs, pixels.dtype)
        depth_mask = jnp.zeros(structure.n_obs, bool)
    theta0, qref = jax.lax.stop_gradient(
        initial_theta(points, pixels, structure, layout, theta_given, gmask))
    fixed_mask = ~np.array(layout.free)
    # Fixed entries carry their given values (and their derivatives) into the residuals.
    theta_base = jnp.where(jnp.asarray(fixed_mask & gmask), theta_given, theta0)

    def fn(x, args):
        base, q, pts, pix, dep = args
        th = base.at[free].set(x)
        return residuals(th, q, pts, pix, dep, depth_mask, layout, structure, model)

    def outer(carry, _):
        # One solve in the chart R = R_ref·Exp(δ), then re-centre the chart at the solution.
        th, q, _, steps, _ = carry
        x, ok, n, code = solve_least_squares(fn, th[free], (th, q, points, pixels, depth), solver, max_steps, tol)
        th, q = _recentre(th.at[free].set(x), q, layout)
        return (th, q, ok, steps + n, code), None

    init = (theta_base, qref, jnp.asarray(False), jnp.asarray(0), jnp.asarray(0))
    (theta, qref, ok, steps, code), _ = jax.lax.scan(outer, init, None, length=2)
    return theta, qref, ok, steps, code


@functools.lru_cache(maxsize=64)
def _jitted_core(structure, model, solver, max_steps, tol, given_mask):
    return jax.jit(functools.partial(fit_arrays, structure=structure, model=model, solver=solver,
                                     max_steps=max_steps, tol=tol, given_mask=given_mask))


def fit(problem: FitProblem, model: FitModel | None = None, *, solver: str = "optimistix.levenberg_marquardt",
        max_steps: int = 200, tol: float | None = None, dtype=None, restarts: bool = True) -> FitResult:
    """Fit the model to a problem with no initial guess; see the module docstring.

    Starts: the linear start (DLT or homography). If that run does not converge
    or leaves observed points behind their eye, a second start is tried with a
    symmetric 90° × 74° frustum as the intrinsics guess (the poses then come from
    the linear start with those intrinsics), and the better converged result is
    kept; the result's ``warnings`` say so.
    """
    model = model or FitModel()
    solver = canonical_solver(solver)
    res = _fit_once(problem, model, solver, max_steps, tol, dtype)
    if restarts and (not res.converged or any("behind" in w for w in res.warnings)):
        layout = res.layout
        guess = dict(zip(("tan_left", "tan_right", "tan_down", "tan_up"), (-1.0, 1.0, -0.75, 0.75)))
        initial = dict(model.initial_dict)
        fixed = set(model.fixed_dict)
        for g in layout.group_names:
            for t, v in guess.items():
                name = f"frustum.{g}.{t}"
                if name not in fixed and name not in initial:
                    initial[name] = v
        alt = _fit_once(problem, dataclasses.replace(model, initial=tuple(sorted(initial.items()))), solver,
                        max_steps, tol, dtype)
        better = alt.converged and (not res.converged or alt.cost < res.cost)
        note = (f"the linear start {'did not converge' if not res.converged else 'left points behind the eye'}; "
                f"a second start (default frustum) was {'kept' if better else 'tried and not better'}.")
        res = alt if better else res
        res.warnings.append(note)
    return res


def _fit_once(problem, model, solver, max_steps, tol, dtype) -> FitResult:
    st = problem.structure
    layout = build_layout(st, model)
    check_counts(layout, st)
    vals, gmask = given_values(layout, st, model)
    dtype = dtype or jnp.result_type(float)
    core = _jitted_core(st, model, solver, int(max_steps), tol, tuple(bool(b) for b in gmask))
    depth = None if problem.depth is None else jnp.asarray(problem.depth, dtype)
    dmask = None if problem.depth_mask is None else jnp.asarray(problem.depth_mask)
    theta, qref, ok, steps, code = core(jnp.asarray(problem.points, dtype), jnp.asarray(problem.pixels, dtype),
                                        depth, dmask, jnp.asarray(vals, dtype))
    return make_result(problem, model, layout, solver, theta, qref, ok, steps, code)


def check_counts(layout: Layout, st: FitStructure) -> None:
    """Refuse problems with fewer residuals than free parameters, or too few points per image for the start."""
    n_res = 2 * st.n_obs + (st.n_obs if st.has_depth else 0)
    n_free = int(np.sum(layout.free))
    if n_res < n_free:
        raise ValueError(f"argument `observations` gives {n_res} residuals for {n_free} free parameters: "
                         "too few points for the free parameters.")
    counts = np.bincount(np.array(st.obs_image), minlength=st.n_images)
    need = 4 if st.planar else 6
    if np.any(counts < need):
        i = int(np.argmin(counts))
        raise ValueError(f"field `observations[{i}]` sees {counts[i]} points; the linear start needs at least "
                         f"{need} ({'planar' if st.planar else 'non-planar'} points).")


@functools.lru_cache(maxsize=32)
def _batched_core(structure, model, solver, max_steps, tol, given_mask, with_depth: bool, sharding):
    """The jitted, vmapped fit and pixel RMS of ``fit_batch`` (one per structure, options and batch layout;
    laid out over devices, inputs and results share ``sharding``)."""
    layout = build_layout(structure, model)
    core = functools.partial(fit_arrays, structure=structure, model=model, solver=solver, max_steps=max_steps,
                             tol=tol, given_mask=given_mask)
    mono = dataclasses.replace(structure, has_depth=False)

    def rms(th, q, p, x):
        r = residuals(th, q, p, x, None, None, layout, mono, model, robust=False)
        return jnp.sqrt(jnp.mean(r ** 2) * 2)

    def run(points, pixels, tg, *depth):
        out = jax.vmap(core)(points, pixels, *depth, tg) if with_depth else \
            jax.vmap(lambda p, x, t: core(p, x, None, None, t))(points, pixels, tg)
        return out + (jax.vmap(rms)(out[0], out[1], points, pixels),)

    if sharding is None:
        return jax.jit(run)
    return jax.jit(per_device(run, sharding), in_shardings=sharding, out_shardings=sharding)


def fit_batch(points, pixels, structure: FitStructure, model: FitModel | None = None, *,
              solver: str = "optimistix.levenberg_marquardt", max_steps: int = 200, tol: float | None = None,
              depth=None, depth_mask=None, devices=None):
    """Many independent problems of one structure in one vmapped, jitted call.

    ``points`` (B, N, 3), ``pixels`` (B, M, 2). Returns a dict of arrays:
    ``theta`` (B, P), ``qref`` (B, P_rot, 4), ``converged``, ``steps``,
    ``reason``, ``rms_px`` and ``names`` (the θ names).

    Devices (docs/scaling.md): inputs laid out over several devices along the
    batch axis (``camfit.shard_batch``) are fitted where they lie, the results
    laid out the same way; ``devices`` lays a batch of any size out over them
    (padded with copies of the last problem, cut back to B).
    """
    model = model or FitModel()
    solver = canonical_solver(solver)
    check_options(max_steps, tol)
    layout = build_layout(structure, model)
    check_counts(layout, structure)
    vals, gmask = given_values(layout, structure, model)
    points = jnp.asarray(points)
    pixels = jnp.asarray(pixels)
    B = pixels.shape[0]
    tg = jnp.broadcast_to(jnp.asarray(vals, pixels.dtype), (B, layout.size))
    args = (points, pixels, tg) + (() if depth is None else (jnp.asarray(depth), jnp.asarray(depth_mask)))
    devs = batch_layout(B, devices, pixels, points, *args[3:])
    if devs is not None:
        args = place_batch(devs, args)
    fn = _batched_core(structure, model, solver, max_steps, tol, tuple(bool(b) for b in gmask), depth is not None,
                       None if devs is None else devs.sharding)
    theta, qref, ok, steps, code, r = finish(devs, fn(*args))
    return dict(theta=theta, qref=qref, converged=ok, steps=steps, reason=code, rms_px=r, names=layout.names)
