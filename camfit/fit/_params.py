"""``fit_params``: the fit as a pure function from arrays to named parameters (jit, vmap, grad).

``jax.grad(lambda px: camfit.fit_params(problem, model, pixels=px)["ipd"])(pixels)`` is d(IPD)/d(pixels)
by implicit differentiation of the optimum (``fit_arrays``), with no private import and no θ indexing.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import concrete_values, is_concrete
from .._compile_cache import Stages, call_traced_once, program_key, program_options
from ._fit import (IMPLICIT_ARGS, check_counts, given_values, optimum_arrays, sensitivity_arrays, solution_arrays,
                   start_arrays, with_given)
from ._model import build_layout, depth_arrays, expand_values
from ._problem import FitModel, FitProblem
from ._solvers import DEFAULT_SOLVER, canonical_solver

TANGENTS = ("tan_left", "tan_right", "tan_down", "tan_up")


def fit_params(problem: FitProblem, model: FitModel | None = None, *, pixels=None, points=None, depth=None,
               weights=None, fixed: dict | None = None, solver: str = DEFAULT_SOLVER, max_steps: int = 200,
               tol: float | None = None) -> dict:
    """Fit ``model`` to ``problem`` and return the fitted parameters by name, as JAX arrays.

    ``pixels`` (M, 2, OpenCV convention), ``points`` (N, 3), ``depth`` (M,), ``weights`` (M,) and the values
    in ``fixed`` replace the problem's or the model's, and may be traced: the result is differentiable in them
    (implicitly, through the optimum), and the function can be jitted or vmapped over them. The
    problem's structure (which point each observation sees, in which image) and which parameters the
    model fits or holds are static. ``fixed`` may only name parameters the model already holds fixed.

    Returns a dict with
    ``rig_poses``: {``position`` (P, 3) in the world, ``quaternion_wxyz`` (P, 4) R_world_eye};
    ``ipd`` (stereo "ipd"); ``stereo``: {``translation`` (3,), ``quaternion_wxyz`` (4,)} (stereo "free",
    the right eye from the left, seed eye axes); ``frustum``: {group: {tan_left, tan_right, tan_down,
    tan_up, near, far}}; ``distortion``: {eye: (8,) k1 k2 p1 p2 k3 k4 k5 k6, or (14,) with s1–s4 τx τy for
    thin_prism and tilted, or a wide lens' terms, ``fit._model.lens_slots``}; ``converged``, ``steps``.
    """
    model = model or FitModel()
    solver = canonical_solver(solver)
    st = problem.structure
    layout = build_layout(st, model)
    check_counts(layout, st, problem.weights if weights is None else None)
    vals, gmask = given_values(layout, st, model)
    dtype = jnp.result_type(float) if pixels is None else jnp.result_type(pixels)
    theta_given = _with_fixed(np.asarray(vals, dtype), layout, fixed, dtype)
    pts, px, dep, dmask, wts = _arrays(problem, dtype, pixels, points, depth, weights)
    static = (st, model, solver, int(max_steps), tol, tuple(bool(b) for b in gmask))
    args = (pts, px, dep, dmask, theta_given, wts)
    values = concrete_values(args)
    if values is None:   # inside the caller's jit or vmap: traced with the caller's program
        solution = _solution_program(*static)(*jax.lax.stop_gradient(args))
        return _optimum_program(*static)(solution, *args)
    # Called on values, or under grad/jvp over values: the start and the solve run as programs of their own
    # with their own XLA options, their traces kept in the persistent cache; a gradient then reuses them and
    # adds only the derivative at the optimum.
    solution = call_traced_once(_solution_on_values(*static), program_key("camfit.fit_params", *static), *values)[1]
    wrt = _first_derivative(args)
    if not wrt:   # no derivative asked for, or a higher one: the exact rule, traced in the caller's derivative
        return _optimum_program(*static)(solution, *args)
    # A first derivative over values: the optimum's sensitivities to the arguments differentiated, as one
    # program of its own kept like the solve's; the derivative traced in the caller's is then their product
    # with the tangents.
    S = call_traced_once(_sensitivity_program(*static, wrt), program_key("camfit.fit_params.S", *static, wrt),
                         solution, *values, options=program_options("once"))
    return _optimum_program(*static, wrt)(solution, *args, S)


# Where ``args`` holds each argument of the optimum that a caller may differentiate (θ_base carries the
# derivatives of ``theta_given``).
_ARG_AT = {"theta_base": 4, "points": 0, "pixels": 1, "depth": 2, "weights": 5}


def _first_derivative(args) -> tuple:
    """The names (``IMPLICIT_ARGS``, in order) of the ``args`` that are tracers of one first derivative over
    values (JVP or linearize tracers of values, all of one trace), or () when none is, or when the derivative
    is of a higher order (a tracer of a tracer, or tracers of two traces), which needs the derivatives of the
    sensitivities themselves."""
    traced = {k: args[i] for k, i in _ARG_AT.items() if isinstance(args[i], jax.core.Tracer)}
    if any(isinstance(getattr(a, "primal", a), jax.core.Tracer) for a in traced.values()):
        return ()
    if len({id(getattr(a, "_trace", a)) for a in traced.values()}) > 1:
        return ()
    return tuple(k for k in IMPLICIT_ARGS if k in traced)


def _with_fixed(theta_given, layout, fixed: dict | None, dtype):
    """θ's given entries with ``fixed``'s values put in; ValueError if ``fixed`` names a fitted parameter."""
    if not fixed:
        return theta_given
    held = {i for i, f in enumerate(layout.free) if not f}
    for name, v in fixed.items():
        idx = np.array(list(expand_values(layout.names, {name: np.zeros(1)}, "fixed")))
        if not set(idx.tolist()) <= held:
            raise ValueError(f"argument `fixed` names {name!r}, which the model fits: hold it in "
                             "`model.fixed` first (which parameters are fitted is static).")
        if is_concrete(v) and is_concrete(theta_given):
            theta_given[idx] = np.broadcast_to(np.asarray(v, dtype), (len(idx),))
        else:   # a traced value: the result is differentiable in it
            theta_given = jnp.asarray(theta_given).at[idx].set(
                jnp.broadcast_to(jnp.asarray(v, dtype), (len(idx),)))
    return theta_given


def _arrays(problem: FitProblem, dtype, pixels, points, depth, weights):
    """(points, pixels, depth, depth_mask, weights): the problem's, each replaced by the argument given, checked."""
    st = problem.structure
    px = _as(problem.pixels if pixels is None else pixels, dtype)
    if px.shape != (st.n_obs, 2):
        raise ValueError(f"argument `pixels` must have shape ({st.n_obs}, 2), got {tuple(px.shape)}.")
    pts = _as(problem.points if points is None else points, dtype)
    if pts.shape != np.shape(problem.points):
        raise ValueError(f"argument `points` must have shape {np.shape(problem.points)}, got {tuple(pts.shape)}.")
    dep = problem.depth if depth is None else depth
    dep = None if dep is None else _as(dep, dtype)
    dmask = None if problem.depth_mask is None else np.asarray(problem.depth_mask)
    wts = problem.weights if weights is None else weights
    wts = None if wts is None else _as(wts, dtype)
    if wts is not None and wts.shape != (st.n_obs,):
        raise ValueError(f"argument `weights` must have shape ({st.n_obs},), got {tuple(wts.shape)}.")
    if wts is not None and is_concrete(wts) and not bool(np.all(np.isfinite(wts) & (np.asarray(wts) >= 0))):
        raise ValueError("argument `weights` must be finite and ≥ 0 (a negative weight has no square root).")
    return pts, px, dep, dmask, wts


def _as(x, dtype):
    """``x`` as an array of ``dtype``: numpy for concrete values (no dispatch before the program), else jax."""
    if is_concrete(x) and not isinstance(x, jax.Array):
        return np.asarray(x, dtype)
    return jnp.asarray(x, dtype)


def _solution_stages(structure, model, solver, max_steps, tol, given_mask) -> tuple:
    """The solve of ``fit_params`` for one static structure and set of options, with no derivatives, in two
    stages ``(args, prior) → …``: the start, (θ_base, qref), then the solve, (θ_base, θ, qref, converged, steps)."""

    def start(args, _):
        pts, px, _, _, theta_given, wts = args
        return start_arrays(pts, px, theta_given, wts, structure=structure, model=model, given_mask=given_mask)

    def solve(args, prior):
        pts, px, dep, dmask, _, wts = args
        base, qref = prior[0]
        th, q, ok, steps, _ = solution_arrays(base, qref, pts, px, dep, dmask, wts, structure=structure, model=model,
                                              solver=solver, max_steps=max_steps, tol=tol)
        return base, th, q, ok, steps

    return start, solve


@functools.lru_cache(maxsize=64)
def _solution_program(*static):
    """``_solution_stages`` as one jitted program (inside the caller's jit or vmap). Kept, so that every call and
    every ``jax.grad``/``jax.vmap``/``jax.jit`` of a new function around ``fit_params`` reuses one trace."""
    start, solve = _solution_stages(*static)
    return jax.jit(lambda *args: solve(args, (start(args, ()),)))


@functools.lru_cache(maxsize=64)
def _solution_on_values(*static) -> Stages:
    """``_solution_stages`` on values: compiled stage by stage, the start with the XLA options of a program run
    once (it compiles several times faster so, and runs once per call), the solve with those of a loop."""
    return Stages(_solution_stages(*static), runs=("once", "often"))


@functools.lru_cache(maxsize=64)
def _sensitivity_program(structure, model, solver, max_steps, tol, given_mask, wrt):
    """The jitted sensitivities of ``_solution_program``'s optimum to the arguments named in ``wrt``
    (``sensitivity_arrays``), on values, with the XLA options of a program run once."""
    layout = build_layout(structure, model)
    free = layout.free_index

    def run(solution, pts, px, dep, dmask, theta_given, wts):
        base, th, q, _, _ = solution
        theta = with_given(base, theta_given, layout, given_mask).at[free].set(th[free])
        dep, dmask = depth_arrays(dep, dmask, structure.n_obs, px.dtype)
        return sensitivity_arrays(theta, q, pts, px, dep, dmask, wts, structure=structure, model=model, wrt=wrt)

    return jax.jit(run, compiler_options=program_options("once") or None)


@functools.lru_cache(maxsize=64)
def _optimum_program(structure, model, solver, max_steps, tol, given_mask, wrt: tuple = ()):
    """The jitted named parameters at ``_solution_program``'s solution, differentiable in the arrays by implicit
    differentiation (``optimum_arrays``); its primal is the solution itself. With ``wrt``, it takes
    ``_sensitivity_program``'s output last and is differentiable once, in those arguments only."""
    layout = build_layout(structure, model)

    def run(solution, pts, px, dep, dmask, theta_given, wts, S=None):
        base, th, q, ok, steps = solution
        base = with_given(base, theta_given, layout, given_mask)   # as ``start_arrays`` put them
        theta, qref = optimum_arrays(th, q, base, pts, px, dep, dmask, wts, structure=structure, model=model,
                                     sensitivity=(wrt, S) if wrt else None)
        return _named(theta, qref, ok, steps, layout)

    return jax.jit(run)


def _named(theta, qref, ok, steps, layout) -> dict:
    """``fit_params``' dict of named parameters from θ and the reference rotations."""
    out = {"rig_poses": {"position": theta[np.array(layout.pose_pos)], "quaternion_wxyz": qref[:-1]},
           "frustum": {g: {n: theta[i] for n, i in zip(TANGENTS + ("near", "far"), row)}
                       for g, row in zip(layout.group_names, layout.frustum)},
           "converged": ok, "steps": steps}
    if layout.ipd is not None:
        out["ipd"] = theta[layout.ipd]
    if layout.rel_pos is not None:
        out["stereo"] = {"translation": theta[np.array(layout.rel_pos)], "quaternion_wxyz": qref[-1]}
    if layout.dist is not None:
        out["distortion"] = {e: theta[np.array(row)] for e, row in zip(layout.dist_eyes, layout.dist)}
    return out
