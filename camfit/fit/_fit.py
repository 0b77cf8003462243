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

from ._buckets import bucketed_problem
from ._closed_form import image_dlts, mirrored_images
from ._start import initial_theta
from .._compile_cache import Stages, call_traced_once, program_key
from ..numerics import NEAR_PLANAR, least_squares, planarity
from ._model import (Layout, _match, build_layout, depth_arrays, expand_values, global_columns, image_rows, lens_slots,
                     lens_start, obs_data, obs_jacobians, obs_layout, obs_residual, pose_columns, residuals)
from ._problem import WIDE_LENSES, FitModel, FitProblem, FitStructure, observations_in_use, structure_arrays
from ._result import FitResult, make_result, report_jacobian, report_poses
from ._sanity import check_fit_arguments, check_step_count, check_tolerance, checked_result
from ..camera._omnidir import XI_MOVES, moved_xi
from ..geometry._quaternion import quat_exp, quat_multiply, quat_normalize
from ._solvers import DEFAULT_SOLVER, REASONS, canonical_solver, default_tol, solve_least_squares
from .._sharding import batch_layout, finish, per_device, place_batch, to_host


def given_values(layout: Layout, structure: FitStructure, model: FitModel):
    """θ-sized (values, initial-or-fixed mask) from the model's ``fixed``/``initial``, the near/far defaults and a
    wide lens' start (``lens_start``)."""
    vals = np.zeros(layout.size)
    mask = np.zeros(layout.size, bool)
    near_far = [(near, far) for *_tangents, near, far in layout.frustum]   # θ indices of each group's planes
    for near, far in near_far:
        vals[near], vals[far] = model.near, model.far
        mask[near] = mask[far] = True
    for i, v in expand_values(layout.names, lens_start(model.distortion), "initial").items():
        vals[i] = v
        mask[i] = True
    for src, field in ((model.initial_dict, "initial"), (model.fixed_dict, "fixed")):
        for i, v in expand_values(layout.names, src, field).items():
            vals[i] = v
            mask[i] = True
    for near, far in near_far:
        if vals[far] >= vals[near] or vals[near] >= 0:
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
               solver: str = DEFAULT_SOLVER, max_steps: int = 200, tol: float | None = None,
               given_mask: tuple | None = None, weights=None):
    """The pure core of ``fit``: arrays in, arrays out.

    Returns ``(theta, qref, converged, steps, reason_code)``. ``theta_given``
    holds the fixed and initial values (θ-sized); which entries are fixed is
    static (the model). ``weights`` (M,) ≥ 0: the observations' weights on their
    squared pixel errors (``FitProblem.weights``), or None. Differentiable in
    ``points``, ``pixels``, ``depth``, ``theta_given`` and ``weights`` by implicit
    differentiation (the optimum's first-order condition, never by unrolling the
    iterations). The two halves, ``start_arrays`` and ``solve_arrays``, are also
    ``fit``'s first two compilation stages (``_jitted_core``).
    """
    theta_base, qref = start_arrays(points, pixels, theta_given, weights, structure=structure, model=model,
                                    given_mask=given_mask)
    return solve_arrays(theta_base, qref, points, pixels, depth, depth_mask, weights, structure=structure,
                        model=model, solver=solver, max_steps=max_steps, tol=tol)


def start_arrays(points, pixels, theta_given, weights=None, *, structure: FitStructure, model: FitModel,
                 given_mask: tuple | None = None, dlts=None):
    """``fit_arrays``' start: (θ_base, qref), the linear start's θ (no derivatives) with the fixed entries of
    ``theta_given`` (and their derivatives) in place, and the reference rotations. ``dlts``: ``image_dlts``
    of the same arrays and structure, when the caller has them (``image_cameras``)."""
    layout = build_layout(structure, model)
    gmask = np.asarray(given_mask if given_mask is not None else np.zeros(layout.size, bool))
    theta0, qref = jax.lax.stop_gradient(
        initial_theta(points, pixels, structure, layout, theta_given, gmask, weights, dlts))
    return with_given(theta0, theta_given, layout, gmask), qref


def with_given(theta, theta_given, layout: Layout, given_mask) -> jax.Array:
    """θ with its fixed, given entries taken from ``theta_given``, so that they carry their values and their
    derivatives into the residuals; the other entries are ``theta``'s, with no derivatives."""
    fixed = ~np.array(layout.free) & np.asarray(given_mask, bool)
    return jnp.where(fixed, theta_given, jax.lax.stop_gradient(theta))


def solve_arrays(theta_base, qref, points, pixels, depth, depth_mask, weights=None, *, structure: FitStructure,
                 model: FitModel, solver: str = DEFAULT_SOLVER, max_steps: int = 200, tol: float | None = None):
    """``fit_arrays``' least squares from ``start_arrays``' (θ_base, qref): (theta, qref, converged, steps,
    reason_code), differentiable by implicit differentiation as ``fit_arrays`` says."""
    th, q, ok, steps, code = solution_arrays(theta_base, qref, points, pixels, depth, depth_mask, weights,
                                             structure=structure, model=model, solver=solver, max_steps=max_steps,
                                             tol=tol)
    theta, qref = optimum_arrays(th, q, theta_base, points, pixels, depth, depth_mask, weights, structure=structure,
                                 model=model)
    return theta, qref, ok, steps, code


def _chart_residuals(layout: Layout, structure: FitStructure, model: FitModel, depth_mask):
    """The residuals as a function of the free entries x of θ, in the chart R = R_ref·Exp(δ): fn(x, (θ_base, q,
    points, pixels, depth, weights)), the function the dense solvers minimise and ``_at_optimum`` differentiates."""
    free = layout.free_index

    def fn(x, args):
        base, q, pts, pix, dep, w = args
        th = base.at[free].set(x)
        return residuals(th, q, pts, pix, dep, depth_mask, layout, structure, model, weights=w)

    return fn


def solution_arrays(theta_base, qref, points, pixels, depth, depth_mask, weights=None, *, structure: FitStructure,
                    model: FitModel, solver: str = DEFAULT_SOLVER, max_steps: int = 200, tol: float | None = None):
    """The solver's run from (θ_base, qref), with no derivatives: (θ, qref, converged, steps, reason_code) in
    the chart of the last solve (``optimum_arrays`` turns it into the differentiable optimum)."""
    layout = build_layout(structure, model)
    free = layout.free_index
    tol = default_tol(pixels.dtype) if tol is None else tol
    depth, depth_mask = depth_arrays(depth, depth_mask, structure.n_obs, pixels.dtype)
    fn = _chart_residuals(layout, structure, model, depth_mask)
    # The solvers see no derivatives (their iterations are never differentiated, nor traced for it); the
    # derivatives of every solver's optimum come from one rule, ``_at_optimum``.
    base0, pts, pix, dep = jax.lax.stop_gradient((theta_base, points, pixels, depth))
    w0 = None if weights is None else jax.lax.stop_gradient(weights)
    if solver == DEFAULT_SOLVER:
        return _engine_fit(base0, qref, pts, pix, dep, depth_mask, layout, structure, model, max_steps, tol, w0)

    def outer(carry, _):
        # One solve in the chart R = R_ref·Exp(δ), then re-centre the chart at the solution.
        th, q, _, steps, _ = carry
        x, ok, n, code = solve_least_squares(fn, th[free], (th, q, pts, pix, dep, w0), solver, max_steps, tol)
        th, q = _recentre(th.at[free].set(x), q, layout)
        return (th, q, ok, steps + n, code), None

    init = (base0, qref, jnp.asarray(False), jnp.asarray(0), jnp.asarray(0))
    return jax.lax.scan(outer, init, None, length=2)[0]


def optimum_arrays(theta, qref, theta_base, points, pixels, depth, depth_mask, weights=None, *,
                   structure: FitStructure, model: FitModel, sensitivity: tuple | None = None):
    """(θ, qref) of ``solution_arrays``' optimum as a function of θ_base's fixed entries, the points, pixels,
    depth and weights, by implicit differentiation: the optimum is a root of ∇½‖r‖² in the chart at the
    solution (its primal is the solution itself, re-centred). ``sensitivity``: (wrt, S), ``sensitivity_arrays``
    at this optimum, computed on values: the first derivative is then S times the tangents of the arguments
    named in ``wrt`` (the others must be constants), with nothing of the residuals traced, and no higher one."""
    layout = build_layout(structure, model)
    free = layout.free_index
    depth, depth_mask = depth_arrays(depth, depth_mask, structure.n_obs, pixels.dtype)
    args = (theta_base, jax.lax.stop_gradient(qref), points, pixels, depth, depth_mask, weights)
    x0 = jax.lax.stop_gradient(theta)[free]
    if sensitivity is None:
        x = _at_optimum(_Chart(layout, structure, model), x0, args)
    else:
        wrt, S = sensitivity
        x = _at_linear(x0, jax.lax.stop_gradient(S), tuple(args[IMPLICIT_ARGS.index(k)] for k in wrt))
    return _recentre(theta_base.at[free].set(x), jax.lax.stop_gradient(qref), layout)


# The arguments of the optimum, by name (``sensitivity_arrays``' ``wrt`` names some of them, in this order).
IMPLICIT_ARGS = ("theta_base", "qref", "points", "pixels", "depth", "depth_mask", "weights")


def sensitivity_arrays(theta, qref, points, pixels, depth, depth_mask, weights=None, *, structure: FitStructure,
                       model: FitModel, wrt: tuple):
    """∂x/∂a at the optimum θ (x its free entries) for each argument a named in ``wrt`` (of ``IMPLICIT_ARGS``,
    θ_base standing for θ, whose fixed entries count): one (n_free, a.size) matrix each, the implicit
    derivative (``_implicit_tangent``) of every tangent at once."""
    layout = build_layout(structure, model)
    chart = _Chart(layout, structure, model)
    curv = curvature_arrays(theta, qref, points, pixels, depth, depth_mask, weights, structure=structure, model=model)
    args = (theta, qref, points, pixels, depth, depth_mask, weights)
    zero = [None if a is None else jnp.zeros(jnp.shape(a), pixels.dtype) for a in args]

    def tangent(ts):
        return _implicit_tangent(chart, curv, tuple(ts[wrt.index(k)] if k in wrt else z
                                                    for k, z in zip(IMPLICIT_ARGS, zero)))

    S = jax.jacrev(tangent)([zero[IMPLICIT_ARGS.index(k)] for k in wrt])
    return tuple(s.reshape(s.shape[0], -1) for s in S)


@jax.custom_jvp
def _at_linear(x, S, args):
    """``x`` as a function of ``args`` whose derivative is ``S`` (``sensitivity_arrays``): ẋ = Σₖ Sₖ·vec(ȧₖ)."""
    return x


@_at_linear.defjvp
def _at_linear_jvp(primals, tangents):
    x, S, _ = primals
    return x, sum((s @ jnp.reshape(d, -1) for s, d in zip(S, tangents[2])), jnp.zeros_like(x))


@dataclasses.dataclass(frozen=True)
class _Chart:
    """The static side of the implicit derivative: which θ entries are free, which observation sees what."""
    layout: Layout
    structure: FitStructure
    model: FitModel


def curvature_arrays(theta, qref, points, pixels, depth, depth_mask, weights=None, *, structure: FitStructure,
                     model: FitModel):
    """The exact second derivatives of ½‖r‖² at θ, as the implicit derivative needs them: (H (P, P), the
    Hessian in θ; C (M, L, E), per observation, ∂²/∂θ_obs∂e of its own ½‖r‖², θ_obs its pose block and the
    shared block (``_observation_columns``), e its pixel, point, then weight (if ``weights``) and depth (if the
    structure has depth)).

    Each observation's residual depends on its own few entries only, so the derivatives are taken per
    observation (forward over reverse) and H is their sum: less to compile than a Hessian of the whole."""
    layout = build_layout(structure, model)
    ol = obs_layout(layout, structure, model)
    idx = _observation_columns(layout, structure)
    d = obs_data(points, pixels, depth, depth_mask, structure)
    e = _observation_extras(d["point"], pixels, depth, weights, structure)

    def loss(v, ex, dd):
        dd = dict(dd, pixel=ex[:2], point=ex[2:5])
        if structure.has_depth:
            dd["depth"] = ex[-1]
        r2 = obs_residual(v[:6], v[6:], qref, dd, ol) ** 2
        # The weight scales the pixel rows' squares (``obs_data``'s √w on them), here as w itself: the loss is
        # smooth in w where √w has no derivative (a weight of 0).
        w = ex[5] if weights is not None else 1.0
        return 0.5 * (w * jnp.sum(r2[:2]) + jnp.sum(r2[2:]))

    def second(v, ex, dd):
        return jax.jacfwd(jax.grad(loss), argnums=(0, 1))(v, ex, dd)

    hv, he = jax.vmap(second)(theta[idx], e, d)
    H = jnp.zeros((layout.size, layout.size), hv.dtype).at[idx[:, :, None], idx[:, None, :]].add(hv)
    return H, he


def _observation_columns(layout: Layout, structure: FitStructure) -> np.ndarray:
    """(M, L): the θ indices each observation's residual depends on: its rig pose's block, then the shared one."""
    pose = np.array(structure.image_pose)[np.array(structure.obs_image)]
    gc = global_columns(layout)
    return np.concatenate([pose_columns(layout)[pose], np.broadcast_to(gc, (structure.n_obs, gc.size))], 1)


def _observation_extras(point, pixel, depth, weights, structure: FitStructure):
    """(M, E): each observation's own data as ``curvature_arrays`` orders it (pixel, point, weight, depth)."""
    cols = [pixel, point]
    if weights is not None:
        cols.append(jnp.asarray(weights, pixel.dtype)[:, None])
    if structure.has_depth:
        cols.append(depth[:, None])
    return jnp.concatenate(cols, 1)


def _implicit_tangent(chart: _Chart, curvature, dargs):
    """ẋ = −H_ff⁻¹·(∂g/∂args·ȧrgs), g = ∇ₓ½‖r‖² over the free entries x, from ``curvature_arrays``' (H, C)."""
    H, C = curvature
    layout, st = chart.layout, chart.structure
    free = layout.free_index
    dbase, _, dpoints, dpixels, ddepth, _, dweights = dargs
    de = _observation_extras(dpoints[np.array(st.obs_point)], dpixels, ddepth, dweights, st)
    held = ~np.array(layout.free)   # the entries of θ_base that reach the residuals (the free ones are x)
    gdot = jnp.zeros(layout.size, de.dtype).at[_observation_columns(layout, st)].add(jnp.einsum("mle,me->ml", C, de))
    gdot = gdot + H @ jnp.where(held, dbase, 0.0)
    return -jnp.linalg.solve(H[free][:, free], gdot[free])


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _at_optimum(chart: _Chart, x, args):
    """``x``, the minimiser of ½‖r‖² over the free entries of θ = θ_base with x put in, as a function of
    ``args`` = (θ_base, qref, points, pixels, depth, depth_mask, weights) by implicit differentiation.

    The primal is the identity (``x`` comes from the solver); the tangent solves H·ẋ = −∂g/∂args·ȧrgs with
    g = ∇ₓ½‖r‖² and H its exact Hessian (``curvature_arrays``, itself differentiable), so derivatives are
    traced and compiled only when asked for.
    """
    return x


@_at_optimum.defjvp
def _at_optimum_jvp(chart, primals, tangents):
    x, args = primals
    theta_base, qref, points, pixels, depth, depth_mask, weights = args
    curv = curvature_arrays(theta_base.at[chart.layout.free_index].set(x), qref, points, pixels, depth, depth_mask,
                            weights, structure=chart.structure, model=chart.model)
    return x, _implicit_tangent(chart, curv, tangents[1])


def _engine_fit(theta, qref, points, pixels, depth, depth_mask, layout: Layout, structure: FitStructure,
                model: FitModel, max_steps: int, tol: float, weights=None):
    """The fit on camfit's engine (``numerics.least_squares``): pose blocks = rig poses, shared block = the rest."""
    ol = obs_layout(layout, structure, model)
    pc, gc = pose_columns(layout), global_columns(layout)
    free = np.array(layout.free)
    # The observations grouped by image, n rows each (short images padded with weight-0 rows), so the
    # eye-frame points and the normal equations are one matrix product per image.
    rows, w = image_rows(structure)
    table = (structure.image_pose, structure.image_eye)
    d = jax.tree.map(lambda a: a[rows.reshape(-1)], obs_data(points, pixels, depth, depth_mask, structure, weights))
    # The engine moves the shared block's free entries only (``gf``); the fixed ones (near/far without depth,
    # unused distortion coefficients, the model's ``fixed``) stay in ``full`` as constants, so the normal
    # equations and the Schur complement are as small as the free parameters.
    gf = np.nonzero(free[gc])[0]
    g_all = theta[gc]

    def full(g):
        return g if gf.size == gc.size else g_all.at[gf].set(g)

    # The free entries of the stereo rotation, as (component, position in the engine's block).
    at = {int(c): j for j, c in enumerate(gf)}
    rel = [] if ol.rel_rot is None else [(k, at[int(c)]) for k, c in enumerate(ol.rel_rot) if int(c) in at]
    rel_k, rel_j = (np.array([v[i] for v in rel], int) for i in (0, 1))

    def recentre(p, g, ref):
        q = quat_normalize(quat_multiply(ref[:-1], quat_exp(p[:, 3:])))
        ref = ref.at[:-1].set(q)
        p = p.at[:, 3:].set(0.0)
        if rel:
            inc = jnp.zeros(3, g.dtype).at[rel_k].set(g[rel_j])
            ref = ref.at[-1].set(quat_normalize(quat_multiply(ref[-1], quat_exp(inc))))
            g = g.at[rel_j].set(0.0)
        return p, g, ref

    res = least_squares(lambda p, g, ref, dd: obs_residual(p, full(g), ref, dd, ol), theta[pc], g_all[gf], qref, d,
                        d["pose"], n_poses=structure.n_poses, recentre=recentre, free_pose=free[pc],
                        max_steps=max_steps, tol=tol, weights=jnp.asarray(w.reshape(-1), pixels.dtype),
                        jac=lambda p, g, ref, dd, _: obs_jacobians(p, full(g), ref, dd, ol, structure.eyes_present,
                                                                   table=table, glob_cols=gf),
                        block=rows.shape[1])
    theta = theta.at[pc].set(res.pose).at[gc[gf]].set(res.glob)
    return theta, res.ref, res.converged, res.steps, res.reason


@functools.lru_cache(maxsize=64)
def _jitted_core(structure, model, solver, max_steps, tol, given_mask, report_structure=None):
    """The jitted fit; with ``report_structure`` (the problem's own), the ``Stages`` of the fit and of the
    report's blocks at the solution (``report_blocks``): (the start, the images' DLTs), ``fit_arrays``' output,
    the report's residuals and Jacobian blocks, its transforms and poses. Called, the stages are one program.

    The order puts the stage that compiles quickest last: with an empty cache, each stage compiles while the
    next is traced, and only the last one's compilation is waited for. Each stage is keyed by what it depends
    on (``Stages.keys``): fits that differ in the solver, its steps or tolerance share the start and the report's
    stages, fits that differ in the start's given values (the further starts) the solve and the report's. The
    start depends on the model only through the layout of θ (not on the loss, say)."""
    if report_structure is None:
        return jax.jit(functools.partial(fit_arrays, structure=structure, model=model, solver=solver,
                                         max_steps=max_steps, tol=tol, given_mask=given_mask))
    layout = build_layout(report_structure, model)

    def start(args, _):
        points, pixels, _, _, theta_given, weights = args
        dlts = (jnp.zeros((0, 3, 4), pixels.dtype) if report_structure.planar else
                image_dlts(points, pixels, report_structure, weights))   # for ``mirrored_images``
        # The DLT start's plain DLTs are these same ones when its structure is the report's.
        return start_arrays(points, pixels, theta_given, weights, structure=structure, model=model,
                            given_mask=given_mask, dlts=dlts if structure == report_structure else None), dlts

    def solve(args, prior):
        points, pixels, depth, depth_mask, _, weights = args
        return solve_arrays(*prior[0][0], points, pixels, depth, depth_mask, weights, structure=structure,
                            model=model, solver=solver, max_steps=max_steps, tol=tol)

    def jacobian(args, prior):
        points, pixels, depth, depth_mask, _, weights = args
        dep, dm = depth_arrays(depth, depth_mask, report_structure.n_obs, pixels.dtype)
        return report_jacobian(*prior[1][:2], points, pixels, dep, dm, weights, layout, report_structure, model)

    def poses(_, prior):
        return report_poses(*prior[1][:2], layout)

    start_layout = build_layout(structure, model)
    keys = (program_key("camfit.fit.start", structure, report_structure, start_layout, given_mask),
            program_key("camfit.fit.solve", structure, model, solver, max_steps, tol),
            program_key("camfit.fit.report", report_structure, model), program_key("camfit.fit.poses", layout))
    return Stages((start, solve, jacobian, poses), runs=("once", "often", "once", "once"), keys=keys)


def fit(problem: FitProblem, model: FitModel | None = None, *, solver: str = DEFAULT_SOLVER,
        max_steps: int = 200, tol: float | None = None, dtype=None, restarts: bool = True) -> FitResult:
    """Fit the model to a problem with no initial guess; see the module docstring.

    Starts: the linear start (DLT or homography). Where its result is doubtful
    (``doubtful_start``: not converged, points behind an eye, an invalid camera,
    or a hard scene — few points per image, near-planar points, a fitted field
    of view below 15° or above 100°), more starts are tried: the homography start
    for near-planar points, and a coarse grid over the field of view
    (``FOV_GRID_DEG``, symmetric frustum, square pixels; the poses then come from
    the linear start with those intrinsics), each with ``MORE_STEPS`` × ``max_steps``.
    Where the linear start's fit ran out of steps, the first further start is that
    fit again with ``MORE_STEPS`` × ``max_steps`` (a slow valley, not a bad start).
    Which fit is kept is ``_better_start``'s rule: a converged one with a lower
    cost (a converged fit in a worse local minimum does not replace a better one
    still descending). ``FitResult.start`` says which won and the warnings say
    what was tried. ``restarts=False``: the linear start only.
    """
    check_fit_arguments(problem, model, dtype)
    model = model or FitModel()
    solver = canonical_solver(solver)
    check_options(max_steps, tol)
    res, dlts = _fit_once(problem, model, solver, max_steps, tol, dtype)
    mirrored = mirrored_images(problem.points, problem.structure, dlts)
    mirrored = mirrored if 2 * len(mirrored) > problem.structure.n_images else []
    if mirrored and _flatness(problem.points) >= NEAR_PLANAR:
        # Off a plane no proper camera fits a mirror image, so the linear start's fit is enough to compare.
        res = _mirror_checked(res, mirrored, problem, model, solver, max_steps, tol, dtype)
        mirrored = []
    why = doubtful_start(res, problem) if restarts else None
    if not why:
        return _mirror_checked(res, mirrored, problem, model, solver, max_steps, tol, dtype)
    best = res
    tried = []
    for name, structure, tangents in _more_starts(res, problem, model, why):
        alt, _ = _fit_once(problem, model, solver, MORE_STEPS * int(max_steps), tol, dtype, tangents=tangents,
                           structure=structure)
        alt.start = name
        tried.append(name)
        if _better_start(alt, best):
            best = alt
    best.warnings.append(f"the linear start was doubtful ({why}); {len(tried)} more starts were tried "
                         f"({', '.join(tried)}); kept: {best.start}.")
    return _mirror_checked(best, mirrored, problem, model, solver, max_steps, tol, dtype)


def _mirror_checked(res: FitResult, mirrored: list, problem: FitProblem, model, solver, max_steps, tol, dtype
                    ) -> FitResult:
    """``res``, or the ValueError blaming ``pixel_convention`` when the linear start's cameras were mirror
    images (``mirrored``, most images) and the pixels upside down fit far better than ``res`` (for near-planar
    points the best fit as given, after the further starts). Near-planar points make mirrored starts by
    chance; there the result says so."""
    if not mirrored:
        return res
    if _mirror_fits_better(res, problem, model, solver, max_steps, tol, dtype):
        raise ValueError(f"field `observations[{mirrored[0]}]`: the data fit a mirror image (the pixels upside "
                         "down fit far better than as given): is `pixel_convention` right?")
    if _flatness(problem.points) < NEAR_PLANAR:
        res.warnings.append("the points lie nearly on one plane; depth is barely determined.")
    return res


FOV_GRID_DEG = (8.0, 25.0, 60.0, 90.0, 120.0)   # horizontal fields of view of the grid starts
MORE_STEPS = 5            # the further starts get this many times `max_steps` (a narrow view's focal length and
                          # depth trade off along a long valley: 8° near-planar rigs took 200–300 steps)
FEW_POINTS = 10           # fewer points than this in some image: a hard scene


MIRROR_GAIN = 0.25        # the pixels upside down must fit with less than this fraction of the cost to blame
                          # `pixel_convention` (a wrong convention leaves a proper camera far off, not a little)


def _mirror_fits_better(res: FitResult, problem: FitProblem, model, solver, max_steps, tol, dtype) -> bool:
    """Whether the pixels upside down (the other pixel convention) fit far better than as given. A linear
    start whose cameras are mirror images (``mirrored_images``) is what a wrong convention gives, but also what
    near-planar points give by chance, where the 3-D DLT is ill-conditioned: the fits decide, not its sign."""
    H = problem.structure.image_size[1]
    px = np.asarray(problem.pixels, np.float64)
    flipped = dataclasses.replace(problem, pixels=np.column_stack([px[:, 0], (H - 1) - px[:, 1]]))
    alt, _ = _fit_once(flipped, model, solver, max_steps, tol, dtype)
    cost, alt_cost = float(res.cost), float(alt.cost)
    if not np.isfinite(alt_cost):
        return False
    return not np.isfinite(cost) or alt_cost < MIRROR_GAIN * cost


def _flatness(points) -> float:
    """s₃/s₁ of the centred points (``numerics.planarity``), compared with ``NEAR_PLANAR``."""
    return float(planarity(points)[1])


def doubtful_start(res: FitResult, problem: FitProblem) -> str:
    """Why the linear start's fit may not be the optimum (empty when it looks sound)."""
    st = problem.structure
    if not res.converged:
        return "it did not converge" if not res.reason.startswith("invalid") else res.reason
    if _points_behind(res):
        return "it left points behind an eye"
    used = observations_in_use(st, problem.weights)
    counts = np.bincount(structure_arrays(st)[3][used], minlength=st.n_images)
    if counts.min() < FEW_POINTS:
        return f"an image has {int(counts.min())} points"
    if not st.planar and _flatness(problem.points) < NEAR_PLANAR:
        return "the points are near-planar"
    if res.model.distortion not in WIDE_LENSES:   # a wide lens' tangents are not its field of view
        for i_left, i_right, *_ in res.layout.frustum:
            tl, tr = res.theta[i_left], res.theta[i_right]
            hfov = np.degrees(np.arctan(tr) - np.arctan(tl))
            if not 15.0 <= hfov <= 100.0:
                return f"the fitted field of view is {hfov:.3g}°"
    if _xi_starts(res):
        return XI_VALLEY
    return ""


XI_VALLEY = "Mei's ξ and the focal length trade along a valley with more than one minimum"


def _xi_starts(res: FitResult) -> list:
    """The further starts of an omnidir fit with ξ free (``camera._omnidir.XI_MOVES``, as the rig path's): [(name,
    θ index → value)], each eye's ξ moved (``moved_xi``), its tangents divided by the focal lengths' factor (the
    same lens near the axis), its distortion at 0; empty for other models."""
    lay = res.layout
    if res.model.distortion != "omnidir":
        return []
    at = lens_slots("omnidir").index("xi")
    starts = []
    for name, move in XI_MOVES:
        given = {}
        for r, row in enumerate(lay.dist):
            if not lay.free[row[at]]:
                continue
            xi_new, scale = moved_xi(res.theta[row[at]], move)
            given.update({i: (xi_new if j == at else 0.0) for j, i in enumerate(row) if lay.free[i]})
            for g in {lay.eye_group[c] for c in range(3) if lay.eye_dist[c] == r}:   # a shared frustum: the first
                for i in lay.frustum[g][:4]:
                    if lay.free[i]:
                        given.setdefault(i, float(res.theta[i]) / scale)
        if given:
            starts.append((f"{name} start", given))
    return starts


def _better_start(alt: FitResult, best: FitResult) -> bool:
    """``fit``'s rule for a further start's fit ``alt`` against the best so far: kept if it converged and has
    the lower cost, or converged where ``best`` neither converged nor ran out of steps with a usable camera
    (``_out_of_steps``: it diverged, or its camera is invalid, or points lie behind an eye), or if both ran out
    of steps and it has the lower cost."""
    if alt.converged:
        return alt.cost < best.cost or not (best.converged or _out_of_steps(best))
    return _out_of_steps(alt) and _out_of_steps(best) and alt.cost < best.cost


def _out_of_steps(res: FitResult) -> bool:
    """Whether a fit stopped at ``max_steps`` (still descending) with a finite cost, a valid camera (else its
    reason says "invalid result") and every point in front of the eyes."""
    return res.reason == REASONS[1] and bool(np.isfinite(res.cost)) and not _points_behind(res)


def _points_behind(res: FitResult) -> bool:
    """Whether the fitted model puts observed points behind their eye (``make_result``'s warning says so)."""
    return any("behind" in w for w in res.warnings)


def _more_starts(res: FitResult, problem: FitProblem, model: FitModel, why: str):
    """(name, structure or None, tangents θ-index → value or None) of each further start."""
    st = problem.structure
    W, H = st.image_size
    if _out_of_steps(res):
        yield "linear start with more steps", None, None
    for name, given in _xi_starts(res):
        yield name, None, given
    if why == XI_VALLEY:
        return
    fixed = set()
    for key in model.fixed_dict:
        fixed.update(_match(res.layout.names, key))
    if not st.planar and _flatness(problem.points) < NEAR_PLANAR:
        yield "homography start (near-planar points)", dataclasses.replace(st, planar=True), None
    for fov in FOV_GRID_DEG:
        tx = float(np.tan(np.radians(fov) / 2))
        ty = tx * H / W
        tangents = {}
        for row in res.layout.frustum:
            for i, v in zip(row[:4], (-tx, tx, -ty, ty)):
                if i not in fixed:
                    tangents[i] = v
        if tangents:
            yield f"fov {fov:g}° start", None, tangents


def _fit_once(problem, model, solver, max_steps, tol, dtype, *, tangents: dict | None = None,
              structure: FitStructure | None = None):
    """(FitResult, the images' plain DLTs) of one fit from the linear start; ``tangents`` (θ index → value) are initial frustum tangents (one
    compilation for every value), ``structure`` replaces the problem's for the start only (planar: the
    homography start on the plane fitted to the points)."""
    st = problem.structure
    layout = build_layout(st, model)
    check_counts(layout, st, problem.weights)
    vals, gmask = given_values(layout, st, model)
    for i, v in (tangents or {}).items():
        vals[i], gmask[i] = v, True
    dtype = dtype or (np.float64 if jax.config.jax_enable_x64 else np.float32)   # jnp's default float
    # The fit runs on the problem padded to its shape bucket (``_buckets.py``: problems of other sizes with
    # the same images share the program); the report's per-observation blocks are cut back to the problem's.
    pb, where = bucketed_problem(problem)
    sb = pb.structure
    start = sb if structure is None else dataclasses.replace(sb, planar=structure.planar)
    gm = tuple(gmask.tolist())
    core = _jitted_core(start, model, solver, int(max_steps), tol, gm, sb)
    # numpy arrays go to the compiled program as they are: jit's own transfer is cheaper than jnp.asarray.
    npd = np.dtype(dtype)
    depth = None if pb.depth is None else np.asarray(pb.depth, npd)
    dmask = None if pb.depth_mask is None else np.asarray(pb.depth_mask)
    key = program_key("camfit.fit", start, sb, model, solver, int(max_steps), tol, gm)
    (_, dlts), out, jac, poses = call_traced_once(core, key, np.asarray(pb.points, npd),
                                                  np.asarray(pb.pixels, npd), depth, dmask, np.asarray(vals, npd),
                                                  np.asarray(pb.weights, npd))
    # Everything to the host at once (each scalar's own conversion was a transfer of its own).
    (theta, qref, ok, steps, code), blocks, dlts = to_host((out, jac[:2] + poses + jac[2:], dlts))
    blocks = (blocks[0][where], blocks[1][where]) + tuple(blocks[2:])
    res = make_result(problem, model, layout, solver, theta, qref, ok, steps, code, blocks=blocks)
    return checked_result(res, problem, model), dlts     # points behind an eye, a collapsed focal length


def check_options(max_steps, tol) -> None:
    """Refuse ``max_steps`` < 1 and a negative or non-finite ``tol``, by name (the rules of ``fit_pose_batch`` too)."""
    check_step_count(max_steps, "max_steps")
    check_tolerance(tol, "tol")


def check_counts(layout: Layout, st: FitStructure, weights=None) -> None:
    """Refuse problems with fewer residuals than free parameters, or too few points per image for the start
    (observations of weight 0 do not count)."""
    used = observations_in_use(st, weights)
    n_res = 2 * int(used.sum()) + (st.n_obs if st.has_depth else 0)
    n_free = sum(layout.free)
    if n_res < n_free:
        raise ValueError(f"argument `observations` gives {n_res} residuals for {n_free} free parameters: "
                         "too few points for the free parameters.")
    counts = np.bincount(structure_arrays(st)[3][used], minlength=st.n_images)
    need = 4 if st.planar else 6
    if np.any(counts < need):
        i = int(np.argmin(counts))
        raise ValueError(f"field `observations[{i}]` sees {counts[i]} points" +
                         ("" if weights is None else " of weight > 0") + "; the linear start needs at least "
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
              solver: str = DEFAULT_SOLVER, max_steps: int = 200, tol: float | None = None,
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
