"""What a fit reports: residuals, covariance σ²(JᵀJ)⁻¹, identifiability, and the
eyes in OpenCV and OpenXR terms (RESULT.json)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._init import tangents_to_k
from ._model import Layout, _match, residuals, rig_transforms
from ._problem import FitModel, FitStructure
from ._problem import EYE_NAMES
from ..geometry._rotvec import matrix_to_rotvec
from ..geometry._quaternion import quat_canonical, quat_from_matrix
from ._solvers import REASONS

RANK_RTOL = 1e-8     # singular values below RANK_RTOL·s_max of the column-scaled J count as zero
NULL_SHARE = 0.05    # a parameter takes part in a null combination when its squared share exceeds this


@dataclasses.dataclass
class FitResult:
    """What a fit returns (see docs/formats.md for RESULT.json)."""

    layout: Layout
    structure: FitStructure
    model: FitModel
    solver: str
    theta: np.ndarray
    qref: np.ndarray
    converged: bool
    iterations: int
    reason: str
    residuals_px: np.ndarray       # (M, 2) predicted − observed, OpenCV pixels
    rms_px: float
    cost: float
    sigma2: float
    covariance: np.ndarray         # over the free parameters
    stddev: dict
    rank: int
    n_free: int
    unidentifiable: list
    null_combinations: list
    outliers: np.ndarray           # indices of observations flagged as outliers (robust losses)
    warnings: list
    T_rig: np.ndarray              # (P, 4, 4) world → rig eye of each pose
    E_offsets: np.ndarray          # (3, 4, 4) rig eye → left, right, mono eye

    def param(self, name: str) -> float:
        return float(self.theta[self.layout.index(name)])



def jacobian(theta, qref, problem, layout, model, which):
    """J of the plain (non-robust) residuals with respect to θ[which] (tangent coordinates for rotations),
    the residuals, and the rig transforms (T_rig (P,4,4), eye offsets E (3,4,4)), in one compiled call."""
    st = problem.structure
    dt = theta.dtype
    pts = jnp.asarray(problem.points, dt)
    pix = jnp.asarray(problem.pixels, dt)
    dep = None if problem.depth is None else jnp.asarray(problem.depth, dt)
    dm = None if problem.depth_mask is None else jnp.asarray(problem.depth_mask)
    out = _jac_fn(layout, st, model, tuple(int(i) for i in which))(theta, qref, pts, pix, dep, dm)
    return tuple(np.asarray(o) for o in out)


@functools.lru_cache(maxsize=32)
def _jac_fn(layout, st, model, which):
    which = np.array(which, dtype=int)

    def both(theta, qref, pts, pix, dep, dm):
        def f(x):
            return residuals(theta.at[which].set(x), qref, pts, pix, dep, dm, layout, st, model, robust=False)

        T_rig, E = rig_transforms(theta, qref, layout)
        return jax.jacfwd(f)(theta[which]), f(theta[which]), T_rig, E

    return jax.jit(both)


@jax.jit
def _opencv_poses(E_eye_world):
    """rvec, tvec (OpenCV axes) and R_world_eye quaternion (w ≥ 0) of a stack of world → eye transforms."""
    F = jnp.diag(jnp.array([1.0, -1.0, -1.0], E_eye_world.dtype))
    R_cv = F @ E_eye_world[..., :3, :3]
    t_cv = jnp.einsum("ij,...j->...i", F, E_eye_world[..., :3, 3])
    Rwe = jnp.swapaxes(E_eye_world[..., :3, :3], -1, -2)
    centre = -jnp.einsum("...ij,...j->...i", Rwe, E_eye_world[..., :3, 3])
    return matrix_to_rotvec(R_cv), t_cv, centre, quat_canonical(quat_from_matrix(Rwe))


def identifiability(J, names):
    """Rank of J and the null combinations of its (column-normalised) columns, by name."""
    norms = np.linalg.norm(J, axis=0)
    zero = norms <= 1e-12 * max(norms.max(initial=0.0), 1e-300)
    Jn = J / np.where(zero, 1.0, norms)
    Jn[:, zero] = 0.0
    # Only V is needed: the full U of a tall J (m × m) costs seconds for a board calibration.
    _, s, Vt = np.linalg.svd(Jn, full_matrices=Jn.shape[0] < Jn.shape[1])
    s_full = np.zeros(J.shape[1])
    s_full[: len(s)] = s
    null = s_full <= RANK_RTOL * max(s_full.max(initial=0.0), 1e-300)
    rank = int(np.sum(~null))
    combos = []
    for v in Vt[null]:
        share = v ** 2
        idx = np.nonzero(share > NULL_SHARE)[0]
        combos.append({names[i]: round(float(v[i]), 6) for i in idx[np.argsort(-share[idx])]})
    unident = sorted({n for c in combos for n in c}, key=list(names).index)
    return rank, unident, combos


def make_result(problem, model, layout, solver, theta, qref, ok, steps, code):
    st = problem.structure
    theta = jnp.asarray(theta)
    free = layout.free_index
    # Candidates for the identifiability report: the free parameters, plus near/far when they are
    # held at defaults only because no depth was observed (so the report can name them).
    user_fixed = set()
    for key in model.fixed_dict:
        user_fixed.update(_match(layout.names, key))
    cand = sorted(set(free.tolist()) | {row[i] for row in layout.frustum for i in (4, 5)
                                         if row[i] not in user_fixed})
    Jc, r, T_rig, E_off = jacobian(theta, qref, problem, layout, model, np.array(cand))
    cand_names = [layout.names[i] for i in cand]
    rank, unident, combos = identifiability(Jc, cand_names)
    col = [cand.index(i) for i in free]
    J = Jc[:, col]
    m, p = J.shape
    rank_free, _, _ = identifiability(J, [layout.names[i] for i in free]) if p else (0, [], [])
    n_pix = 2 * st.n_obs
    res_px = r[:n_pix].reshape(-1, 2)
    per_point = np.linalg.norm(res_px, axis=1)
    rms = float(np.sqrt(np.mean(per_point ** 2)))
    if model.loss != "l2":
        outliers = np.nonzero(per_point > 3.0 * model.loss_scale)[0]
    else:
        mad = np.median(per_point) * 1.4826
        outliers = np.nonzero(per_point > max(5.0 * mad, 1e-9) + 0.0)[0] if mad > 0 else np.zeros(0, int)
    # The noise estimate and JᵀJ: with a robust loss the flagged outliers carry (almost) no weight
    # in the fit, so they are left out here too; with plain least squares every row counts.
    keep = np.ones(len(r), bool)
    if model.loss != "l2" and len(outliers):
        keep[np.concatenate([2 * outliers, 2 * outliers + 1])] = False
    Jk, rk = J[keep], r[keep]
    ssr = float(np.sum(r ** 2))
    dof = int(np.sum(keep)) - rank_free
    sigma2 = float(np.sum(rk ** 2)) / dof if dof > 0 else float("nan")
    # Column-scale before the pseudo-inverse: parameters of very different scales (a far plane of
    # hundreds of metres beside angles) would otherwise fall under rcond and get a variance of ~0.
    cs = np.linalg.norm(Jk, axis=0) if p else np.zeros(0)
    cs = np.where(cs > 0, cs, 1.0)
    Js = Jk / cs
    cov = sigma2 * np.linalg.pinv(Js.T @ Js, rcond=1e-12, hermitian=True) / np.outer(cs, cs) if p else np.zeros((0, 0))
    sd = np.sqrt(np.clip(np.diag(cov), 0, None)) if p else np.zeros(0)
    stddev = {}
    for j, i in enumerate(free):
        stddev[layout.names[i]] = None if layout.names[i] in unident else float(sd[j])
    warnings = []
    if not bool(ok):
        warnings.append(f"the solver stopped without converging ({REASONS[int(code)]}).")
    E_img = E_off[np.array(st.image_eye)] @ T_rig[np.array(st.image_pose)]
    X = np.asarray(problem.points)[np.array(st.obs_point)]
    Eo = E_img[np.array(st.obs_image)]
    z = np.einsum("nj,nj->n", Eo[:, 2, :3], X) + Eo[:, 2, 3]
    behind = int(np.sum(z >= 0))
    if behind:
        warnings.append(f"{behind} observed points lie behind their eye in the fitted model.")
    return FitResult(layout, st, model, solver, np.asarray(theta), np.asarray(qref), bool(ok), int(steps),
                     REASONS[int(code)], res_px, rms, ssr, sigma2, cov, stddev, rank, len(free), unident, combos,
                     outliers, warnings, T_rig, E_off)


def _frustum_of(res, g):
    row = res.layout.frustum[g]
    tl, tr, td, tu, n, f = (res.theta[i] for i in row)
    an = -n
    return dict(l=tl * an, r=tr * an, b=td * an, t=tu * an, n=n, f=f)


def result_to_dict(res) -> dict:
    """RESULT.json (documented in docs/formats.md)."""
    lay, st = res.layout, res.structure
    W, H = st.image_size
    T_rig, E = res.T_rig, res.E_offsets
    eyes_present = st.eyes_present
    P = st.n_poses
    stack = np.stack([E[e] @ T_rig[k] for e in eyes_present for k in range(P)] +
                     [T_rig[k] for k in range(P)] + [E[1] @ T_rig[k] for k in range(P)])
    rv, tv, centres, quats = (np.asarray(a) for a in _opencv_poses(jnp.asarray(stack)))
    eyes_out = {}
    for j, e in enumerate(eyes_present):
        name = EYE_NAMES[e]
        g = lay.eye_group[e]
        fr = _frustum_of(res, g)
        tans = np.array([res.theta[i] for i in lay.frustum[g][:4]])
        K = np.asarray(tangents_to_k(tans, W, H))
        fov = dict(angle_left=float(np.arctan(tans[0])), angle_right=float(np.arctan(tans[1])),
                   angle_up=float(np.arctan(tans[3])), angle_down=float(np.arctan(tans[2])))
        per_pose = [dict(rvec=rv[j * P + k].tolist(), tvec=tv[j * P + k].tolist(),
                         position=centres[j * P + k].tolist(), quaternion_wxyz=quats[j * P + k].tolist())
                    for k in range(P)]
        if lay.dist is None:
            dist = [0.0] * 5
        else:
            dist = [float(res.theta[i]) for i in lay.dist[lay.eye_dist[e]]][: (5 if res.model.distortion ==
                                                                                "radtan5" else 8)]
        eyes_out[name] = dict(fov=fov, frustum={k: float(v) for k, v in fr.items()},
                              opencv=dict(K=K.tolist(), dist=dist, poses=per_pose))
    # Rig poses: the cyclopean eye (for "free": midpoint of the eye centres, left eye's orientation).
    n_e = len(eyes_present)
    rig = []
    for k in range(P):
        c = centres[n_e * P + k]
        if lay.stereo == "free":
            c = (c + centres[(n_e + 1) * P + k]) / 2
        rig.append(dict(position=c.tolist(), quaternion_wxyz=quats[n_e * P + k].tolist()))
    out = dict(
        status=dict(converged=res.converged, iterations=res.iterations, reason=res.reason, solver=res.solver,
                    warnings=res.warnings),
        rms_px=res.rms_px,
        model=dict(stereo=lay.stereo, frustum=res.model.frustum, distortion=res.model.distortion,
                   loss=res.model.loss),
        ipd=None, rig_poses=rig, eyes=eyes_out,
        stddev=res.stddev, sigma2_px2=res.sigma2,
        rank=res.rank, n_free=res.n_free, unidentifiable=res.unidentifiable,
        null_combinations=res.null_combinations,
        residuals_px=res.residuals_px.tolist(), outliers=res.outliers.tolist(),
        parameters={n: float(v) for n, v in zip(lay.names, res.theta)},
    )
    if lay.stereo == "ipd":
        out["ipd"] = res.param("ipd")
    elif lay.stereo == "free":
        Rrl = E[1][:3, :3]
        Rcv = np.diag([1.0, -1, -1]) @ Rrl @ np.diag([1.0, -1, -1])
        Tcv = np.diag([1.0, -1, -1]) @ E[1][:3, 3]
        out["ipd"] = float(np.linalg.norm(E[1][:3, 3]))
        out["stereo_opencv"] = dict(R=Rcv.tolist(), T=Tcv.tolist())
    if lay.stereo in ("ipd",) and set(eyes_present) == {0, 1}:
        Rrl = E[1] @ np.linalg.inv(E[0])
        F = np.diag([1.0, -1, -1])
        out["stereo_opencv"] = dict(R=(F @ Rrl[:3, :3] @ F).tolist(), T=(F @ Rrl[:3, 3]).tolist())
    return out


