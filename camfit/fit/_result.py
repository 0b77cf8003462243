"""What a fit reports: residuals, covariance σ²(JᵀJ)⁻¹, identifiability, and the
eyes in OpenCV and OpenXR terms (RESULT.json)."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from threadpoolctl import ThreadpoolController

from ..camera._models import OPENCV_D
from ..camera._pixels import OPENCV_FLIP, eye_to_opencv_frame, flip_axes, opencv_quat_of_eye
from ._closed_form import tangents_to_k
from ..numerics import arrow_inverse, normal_equations, scaled_covariance, spd_inverse
from ._model import (N_DIST, Layout, _match, dense_jacobian, depth_arrays, global_columns, image_table, lens_project,
                     lens_slots, observation_jacobian, pose_columns, rig_transforms)
from ._problem import EYE_NAMES, WIDE_LENSES, FitModel, FitStructure, observations_in_use, structure_arrays
from ..geometry._quaternion import quat_from_matrix, quat_log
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
    start: str = "linear start"    # which start the kept result came from (``fit`` tries more when doubtful)
    opencv_poses: tuple | None = None   # (rvec, tvec, centre, quaternion) of every eye × pose, then each rig pose
    unseen: np.ndarray | None = None    # (M,) observations the fitted model cannot see (``observations_unseen``)

    def param(self, name: str) -> float:
        return float(self.theta[self.layout.index(name)])



def report_blocks(theta, qref, points, pixels, depth, depth_mask, weights, layout, structure, model):
    """What the report needs from the model at the solution, as JAX arrays: ``report_jacobian``'s residuals,
    Jacobian blocks and normal matrices, then ``report_poses``' rig transforms T_rig (P, 4, 4), eye offsets
    E (3, 4, 4) and OpenCV poses. ``fit`` computes them in its compiled program."""
    rb, Jb, normals = report_jacobian(theta, qref, points, pixels, depth, depth_mask, weights, layout, structure,
                                      model)
    return ReportBlocks(rb, Jb, *report_poses(theta, qref, layout), normals)


def report_jacobian(theta, qref, points, pixels, depth, depth_mask, weights, layout, structure, model):
    """(the plain residuals r (M, k) and their Jacobian blocks (M, k, 6 + G) per observation
    (``observation_jacobian``), (``report_normal``'s JᵀJ over θ with ``weights`` (M,) or None, then
    ``candidate_inverse`` of the first))."""
    rb, Jb = observation_jacobian(theta, qref, points, pixels, depth, depth_mask, layout, structure, model)
    normals = report_normal(rb, Jb, weights, layout, structure, model)
    return rb, Jb, normals + (candidate_inverse(normals[0], layout, structure, model),)


def report_poses(theta, qref, layout):
    """``report_blocks``' transforms: (T_rig (P, 4, 4), E (3, 4, 4), the OpenCV poses of ``_poses_of``)."""
    T_rig, E = rig_transforms(theta, qref, layout)
    return T_rig, E, _poses_of(T_rig, E)


def report_normal(rb, Jb, weights, layout: Layout, structure: FitStructure, model: FitModel):
    """JᵀJ over all of θ (θ × θ) of ``observation_jacobian``'s blocks, each pixel row × √weight (weight 0: a
    row of no observation): (over every row, over the rows the covariance keeps: without the pixel rows of a
    robust loss's outliers (``robust_outliers``), which ``_make_result`` leaves out of the noise estimate too;
    None with l2). The products are the engine's (``normal_equations``: one per image where the rows come by
    image). Non-finite entries (a diverged fit) count as 0, so that the eigensolvers still run."""
    M, k = rb.shape
    w = jnp.ones((M,), rb.dtype) if weights is None else jnp.asarray(weights, rb.dtype)
    _, image_pose, _, obs_image = structure_arrays(structure)
    table = image_table(structure)
    block = M // structure.n_images if table is not None else 1
    Jb = jnp.where(jnp.isfinite(Jb), Jb, 0.0)
    per_point = jnp.sqrt(jnp.sum(rb[:, :2] ** 2, 1))
    out = []
    for keep in [None] + ([] if model.loss == "l2" else [~robust_outliers(per_point, model)]):
        sw = jnp.sqrt(w) if keep is None else jnp.where(keep, jnp.sqrt(w), 0.0)
        scale = jnp.concatenate([jnp.stack([sw, sw], 1)] + ([jnp.ones((M, k - 2), rb.dtype)] if k > 2 else []), 1)
        J = Jb * scale[..., None]
        ne = normal_equations(lambda *_: (rb, J[..., :6], J[..., 6:]), None, None, None, None,
                              jnp.asarray(image_pose[obs_image]), jnp.ones((M,), rb.dtype),
                              jnp.ones((structure.n_poses, 6), bool), structure.n_poses, block)
        out.append(normal_matrix((ne.U, ne.W, ne.V), layout))
    return out[0], (out[1] if len(out) > 1 else None)


OUTLIER_SCALES = 3.0   # with a robust loss, a point whose error exceeds this many loss scales is an outlier


def robust_outliers(per_point, model: FitModel):
    """The robust loss's outlier rule, its one home (numpy or JAX arrays): the points whose pixel error
    ``per_point`` exceeds OUTLIER_SCALES loss scales. The report (``_make_result``) lists them and leaves them
    out of the noise estimate; the covariance's normal matrix (``report_normal``) leaves out their rows."""
    return per_point > OUTLIER_SCALES * model.loss_scale


def normal_matrix(UWV, layout: Layout):
    """JᵀJ over all of θ (θ × θ) from its blocks (U (P, 6, 6), W (P, 6, G), V (G, G))."""
    U, W, V = UWV
    pc, gc = pose_columns(layout), global_columns(layout)
    N = jnp.zeros((layout.size, layout.size), U.dtype)
    N = N.at[pc[:, :, None], pc[:, None, :]].set(U)
    N = N.at[pc[:, :, None], gc[None, None, :]].set(W)
    N = N.at[gc[None, :, None], pc[:, None, :]].set(jnp.swapaxes(W, -1, -2))
    return N.at[gc[:, None], gc[None, :]].set(V)


@functools.lru_cache(maxsize=256)
def report_candidates(layout: Layout, model: FitModel) -> np.ndarray:
    """The θ indices the identifiability report judges, sorted (read-only): the free parameters, plus near/far
    where they are held at defaults only because no depth was observed (so that the report can name them)."""
    user_fixed = set()
    for key in model.fixed_dict:
        user_fixed.update(_match(layout.names, key))
    cand = np.array(sorted(set(layout.free_index.tolist()) | (_near_far(layout) - user_fixed)), int)
    cand.setflags(write=False)
    return cand


def _near_far(layout: Layout) -> set:
    """The θ indices of every frustum's near and far planes."""
    return {row[i] for row in layout.frustum for i in (4, 5)}


def _candidate_pose_blocks(cand: np.ndarray, structure: FitStructure) -> int:
    """How many pose blocks lead the candidates' N (the pose blocks come first in θ): all or none."""
    n_pose = 6 * structure.n_poses
    return structure.n_poses if len(cand) >= n_pose and cand[n_pose - 1] == n_pose - 1 else 0


@functools.lru_cache(maxsize=256)
def _expected_live(layout: Layout, model: FitModel, has_depth: bool) -> np.ndarray:
    """Which candidates the data are expected to see (read-only mask over ``report_candidates``): all but the
    near/far entries without depth observations, whose columns are zero."""
    cand = report_candidates(layout, model)
    unseen = set() if has_depth else _near_far(layout)
    mask = np.array([int(c) not in unseen for c in cand], bool)
    mask.setflags(write=False)
    return mask


def candidate_inverse(N, layout: Layout, structure: FitStructure, model: FitModel):
    """(Nₛ⁻¹, ‖Nₛ⁻¹‖_F·‖Nₛ‖_∞) of Nₛ, N over the candidates the data are expected to see (``_expected_live``)
    with its columns normalised, which ``_full_rank_inverse`` takes where those are the live ones; by
    ``arrow_inverse`` where the pose blocks lead. A singular block gives a non-finite inverse or a bound far
    beyond the test's 1e10 (then the host decides), never an error."""
    cand = report_candidates(layout, model)
    cols = cand[_expected_live(layout, model, bool(structure.has_depth))]
    Nc = N[cols[:, None], cols[None, :]]
    norms = jnp.sqrt(jnp.clip(jnp.diagonal(Nc), 0.0, None))
    nl = jnp.where(norms > 0, norms, 1.0)
    Ns = Nc / (nl[:, None] * nl[None, :])
    blocks = _candidate_pose_blocks(cols, structure)
    inv = arrow_inverse(Ns, blocks) if blocks else spd_inverse(Ns)
    return inv, jnp.sqrt(jnp.sum(inv * inv)) * jnp.max(jnp.sum(jnp.abs(Ns), 1), initial=0.0)   # 0 × 0: empty


def _poses_of(T_rig, E):
    """OpenCV poses of every eye (left, right, mono) at every rig pose, then of each rig pose: (4P, …)."""
    stack = jnp.concatenate([jnp.einsum("eij,pjk->epik", E, T_rig).reshape(-1, 4, 4), T_rig])
    return _opencv_poses_raw(stack)


def _from_blocks(blocks, layout, structure, which):
    rb, Jb, T_rig, E = (np.asarray(o) for o in blocks[:4])
    r, J = dense_jacobian(rb, Jb, layout, structure)
    return J[:, np.asarray(which, int)], r, T_rig, E


def jacobian(theta, qref, problem, layout, model, which):
    """J of the plain (non-robust) residuals with respect to θ[which] (tangent coordinates for rotations),
    the residuals, and the rig transforms (T_rig (P,4,4), eye offsets E (3,4,4)), in one compiled call."""
    return _from_blocks(_blocks_of(theta, qref, problem, layout, model), layout, problem.structure, which)


def _blocks_of(theta, qref, problem, layout, model):
    st = problem.structure
    dt = jnp.asarray(theta).dtype
    dep, dm = depth_arrays(None if problem.depth is None else jnp.asarray(problem.depth, dt),
                           None if problem.depth_mask is None else jnp.asarray(problem.depth_mask), st.n_obs, dt)
    w = None if problem.weights is None else jnp.asarray(problem.weights, dt)
    return _blocks_fn(layout, st, model)(jnp.asarray(theta), jnp.asarray(qref), jnp.asarray(problem.points, dt),
                                         jnp.asarray(problem.pixels, dt), dep, dm, w)


@functools.lru_cache(maxsize=32)
def _blocks_fn(layout, st, model):
    return jax.jit(lambda *a: report_blocks(*a, layout, st, model))


def _opencv_poses_raw(E_eye_world):
    """rvec, tvec (OpenCV axes) and R_world_eye quaternion (w ≥ 0) of a stack of world → eye transforms.

    One matrix → quaternion conversion (of R_world_eye); OpenCV's rotation is its exact flip
    (``opencv_quat_of_eye``), so the rvec is that quaternion's log."""
    Rwe = jnp.swapaxes(E_eye_world[..., :3, :3], -1, -2)
    centre = -jnp.einsum("...ij,...j->...i", Rwe, E_eye_world[..., :3, 3])
    q_we = quat_from_matrix(Rwe)   # canonical (w ≥ 0)
    return quat_log(opencv_quat_of_eye(q_we)), flip_axes(E_eye_world[..., :3, 3]), centre, q_we


def _column_norms(diag):
    """J's column norms from the diagonal of JᵀJ."""
    return np.sqrt(np.clip(diag, 0.0, None))


def _live(norms):
    """The columns the data see: norm above 1e-12 of the largest column norm."""
    return norms > 1e-12 * max(norms.max(initial=0.0), 1e-300)


def _full_rank(N, names):
    """``identifiability``'s result from N = JᵀJ when every column the data see is well determined (the
    eigenvalues of the column-normalised N all above 1e-10 of the largest: every singular value of J above
    1e-5 of the largest, far above RANK_RTOL, and N's rounding is ~1e-16 of it); None otherwise. Columns the
    data do not see at all (near/far without depth) are their own null combinations."""
    return _full_rank_inverse(N, names)[0]


def _full_rank_inverse(N, names, pre=None):
    """(``_full_rank``'s result, the live columns, the inverse of the column-normalised N over them or None).

    The test first by the inverse: for a Gram matrix Nₛ (unit diagonal, eigenvalues ≥ −rounding), a finite
    Nₛ⁻¹ with ‖Nₛ⁻¹‖_F·‖Nₛ‖_∞ < 1e10 bounds λ_max/λ_min below 1e10, so every eigenvalue is positive and above
    1e-10 of the largest; only where that bound says nothing do the eigenvalues decide (``eigvalsh``, twice
    the inverse's cost). The inverse is the covariance's when the live columns are the free ones.
    ``pre``: (Nₛ⁻¹ and its bound over the columns ``pre[3]`` (a mask), computed in the fit's program
    (``candidate_inverse``), N's diagonal), used where those columns are the live ones; ``N`` may then be a
    callable that gives N, only built where ``pre`` is not used."""
    diag = np.diag(N) if pre is None else pre[2]
    norms = _column_norms(diag)
    live = _live(norms)
    if int(live.sum()) == 0:
        return None, live, None
    zero = ~live
    if (pre is not None and np.array_equal(live, pre[3]) and np.isfinite(pre[1]) and pre[1] < 1e10
            and np.all(np.isfinite(pre[0]))):
        inv = pre[0]
    else:
        full, inv = _dense_full_rank_inverse(N() if callable(N) else N, live, norms)
        if not full:
            return None, live, None
    dead = [names[i] for i in np.nonzero(zero)[0]]
    return (int(live.sum()), dead, [{n: 1.0} for n in dead]), live, inv


def _dense_full_rank_inverse(N, live, norms):
    """``_full_rank_inverse``'s test on numpy's dense inverse of Nₛ: (full rank?, the inverse, or None where
    only the eigenvalues certify the full rank)."""
    nl = norms[live]
    Ns = (N if live.all() else N[np.ix_(live, live)]) / np.outer(nl, nl)
    try:
        inv = np.linalg.inv(Ns)
    except np.linalg.LinAlgError:
        inv = None
    if inv is None or not (np.all(np.isfinite(inv)) and
                           np.linalg.norm(inv) * np.max(np.sum(np.abs(Ns), 1)) < 1e10):
        inv = None
        lam = np.linalg.eigvalsh(Ns)
        if lam[0] <= 1e-10 * lam[-1]:
            return False, None
    return True, inv


def identifiability_from_normal(N, names, dense):
    """``identifiability`` of a J given by its normal matrix N = JᵀJ: ``dense()`` (J) is built only when some
    combination may be null."""
    return _full_rank(N, names) or identifiability(dense(), names)


def identifiability(J, names):
    """Rank of J and the null combinations of its (column-normalised) columns, by name."""
    norms = np.linalg.norm(J, axis=0)
    zero = ~_live(norms)
    Jn = J / np.where(zero, 1.0, norms)
    Jn[:, zero] = 0.0
    # The common case first (p × p, cheap): full rank, nothing to report, no SVD of the tall J needed.
    if J.shape[0] >= int((~zero).sum()):
        full = _full_rank(J.T @ J, names)
        if full is not None:
            return full
    # Only V is needed. For a tall J, the SVD of R from J = QR has the same singular values and right
    # vectors and costs a fraction of the SVD of J itself.
    if Jn.shape[0] > Jn.shape[1]:
        Jn = np.linalg.qr(Jn, mode="r")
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


def invalid_parameters(layout: Layout, theta: np.ndarray) -> list[str]:
    """What makes fitted parameters no camera, one phrase each (empty when valid): non-finite values, a
    frustum with tan_left ≥ tan_right or tan_down ≥ tan_up (fx or fy ≤ 0, l ≥ r, b ≥ t), a negative IPD."""
    out = []
    bad = [] if np.all(np.isfinite(theta)) else [n for n, v in zip(layout.names, theta) if not np.isfinite(v)]
    if bad:
        out.append(f"non-finite {', '.join(bad[:3])}" + (" …" if len(bad) > 3 else ""))
    for g, row in zip(layout.group_names, layout.frustum):
        tl, tr, td, tu = (float(theta[i]) for i in row[:4])
        if not tl < tr:
            out.append(f"frustum.{g}: tan_left {tl:.6g} ≥ tan_right {tr:.6g} (l ≥ r, fx ≤ 0)")
        if not td < tu:
            out.append(f"frustum.{g}: tan_down {td:.6g} ≥ tan_up {tu:.6g} (b ≥ t, fy ≤ 0)")
    if layout.ipd is not None and float(theta[layout.ipd]) < 0:
        out.append(f"ipd {float(theta[layout.ipd]):.6g} < 0 (the eyes swapped)")
    return out


def make_result(problem, model, layout, solver, theta, qref, ok, steps, code, blocks=None):
    """The ``FitResult`` of a solution; ``blocks``: ``report_blocks`` at it, when the fit computed them."""
    # The report's matrices are small (p ≲ a few hundred): multithreaded BLAS only adds synchronisation.
    with _BLAS.limit(limits=1, user_api="blas"):
        return _make_result(problem, model, layout, solver, theta, qref, ok, steps, code, blocks)


_BLAS = ThreadpoolController()


def _median(x):
    """``np.median`` of a 1-D array (the same value: the middle one, or the mean of the two middle ones; NaN
    where one is NaN) by ``np.partition``, without np.median's generic machinery (a visible share of a warm fit)."""
    n = len(x)
    if n == 0 or np.isnan(x).any():
        return np.float64(np.nan)
    k = n // 2
    if n % 2:
        return np.partition(x, k)[k]
    part = np.partition(x, (k - 1, k))
    return (part[k - 1] + part[k]) / 2


class ReportBlocks(NamedTuple):
    """``report_blocks``' arrays by name (the fit's program returns them as a plain tuple in this order)."""

    residuals: object        # rb (M, k): the plain residuals per observation
    jacobian: object         # Jb (M, k, 6 + G): their Jacobian blocks
    T_rig: object            # (P, 4, 4) world → rig eye
    E: object                # (3, 4, 4) rig eye → left, right, mono eye
    poses: object            # ``_poses_of``' OpenCV poses
    normals: object          # ``ReportNormals``' fields as a tuple


class ReportNormals(NamedTuple):
    """``report_jacobian``'s normal matrices by name: JᵀJ over θ of every row, of the rows the covariance
    keeps (None with l2), and ``candidate_inverse``'s (Nₛ⁻¹, its bound)."""

    all: object
    keep: object
    candidate: object


class _Rows(NamedTuple):
    """The residual rows of a result (``_residual_rows``)."""

    res_px: np.ndarray       # (M, 2) plain pixel errors, whatever the weights
    per_point: np.ndarray    # (M,) their norms
    used: np.ndarray         # (M,) the observations in use (weight > 0)
    sw: np.ndarray | None    # √w per row entry of rb, or None without weights
    rb: np.ndarray           # the weighted residual blocks
    r: np.ndarray            # the weighted residual vector (pixel rows, then depth rows)
    rms: float               # over the observations in use


def _residual_rows(problem, rb) -> _Rows:
    st = problem.structure
    res_px = rb[:, :2]
    per_point = np.sqrt(np.sum(res_px * res_px, axis=1))   # np.linalg.norm's own sum, without its overhead
    used = observations_in_use(st, problem.weights)
    sw = None
    if problem.weights is not None:
        # Weighted observations: the rows of r and J (the normal equations, the noise estimate, the null
        # directions) carry √w on their pixel rows; the RMS and the outlier rule are over the observations in use.
        w = np.asarray(problem.weights, np.float64)
        sw = np.ones(rb.shape)
        sw[:, :2] = np.sqrt(w)[:, None]
        rb = rb * sw
    r = np.concatenate([rb[:, :2].reshape(-1)] + ([rb[:, 2]] if st.has_depth else []))
    in_use = per_point if problem.weights is None else per_point[used]
    return _Rows(res_px, per_point, used, sw, rb, r, float(np.sqrt(np.mean(in_use ** 2))))


def _outliers(rows: _Rows, model, weighted: bool) -> np.ndarray:
    """The flagged observations: the robust loss's rule (``robust_outliers``), or beyond 5 MAD with l2."""
    if model.loss != "l2":
        return np.nonzero(rows.used & robust_outliers(rows.per_point, model))[0]
    in_use = rows.per_point[rows.used] if weighted else rows.per_point
    mad = _median(in_use) * 1.4826
    return (np.nonzero(rows.used & (rows.per_point > max(5.0 * mad, 1e-9) + 0.0))[0] if mad > 0
            else np.zeros(0, int))


def _rank(blocks: ReportBlocks, rows: _Rows, N_all, layout, model, st):
    """(the identifiability of the candidates (rank, unidentifiable, null combinations), the rank over the
    free parameters, ``_full_rank_inverse``'s result, its live candidates and their inverse)."""
    free = layout.free_index
    cand = report_candidates(layout, model)
    diag_all = np.diag(N_all)

    def dense(cols):
        def J():
            # A diverged fit (non-finite values; reported not converged below) must not crash the eigensolvers.
            Jb = np.asarray(blocks.jacobian)
            Jb = Jb if rows.sw is None else Jb * rows.sw[..., None]
            Jd = _from_blocks((rows.rb, Jb) + tuple(blocks[2:]), layout, st, cols)[0]
            return np.where(np.isfinite(Jd), Jd, 0.0)
        return J

    cand_names = [layout.names[i] for i in cand]
    pre = tuple(np.asarray(a) for a in ReportNormals(*blocks.normals).candidate) + (
        diag_all[cand], _expected_live(layout, model, st.has_depth))
    full, live_cand, inv_cand = _full_rank_inverse(lambda: N_all[np.ix_(cand, cand)], cand_names, pre)
    if full is not None:
        # Every live candidate column well determined: so is every live free one (the free columns are some
        # of the candidates; a principal submatrix's eigenvalues lie within the whole's), and JᵀJ over the
        # free parameters is inverted directly (``_covariance``).
        rank, unident, combos = full
        rank_free = int(np.sum(_live(_column_norms(diag_all[free])))) if len(free) else 0
    else:
        rank, unident, combos = identifiability(dense(cand)(), cand_names)
        rank_free, _, _ = identifiability_from_normal(N_all[np.ix_(free, free)], [layout.names[i] for i in free],
                                                      dense(free)) if len(free) else (0, [], [])
    return (rank, unident, combos), rank_free, (full, np.asarray(cand)[live_cand], inv_cand)


def _noise(rows: _Rows, outliers, model, rank_free: int, n_pix: int) -> float:
    """σ² = Σr² / dof over the rows in use; with a robust loss the flagged outliers carry (almost) no weight
    in the fit, so they are left out here too; with plain least squares every row counts."""
    keep = np.ones(len(rows.r), bool)
    keep[:n_pix] = np.repeat(rows.used, 2)       # weight-0 rows are no residuals (the degrees of freedom)
    if model.loss != "l2" and len(outliers):
        keep[np.concatenate([2 * outliers, 2 * outliers + 1])] = False
    dof = int(np.sum(keep)) - rank_free
    return float(np.sum(rows.r[keep] ** 2)) / dof if dof > 0 else float("nan")


def _covariance(N_keep, same_as_all: bool, free, sigma2: float, full_rank, rank_free: int):
    """σ²·(JᵀJ)⁻¹ over the free parameters, column-scaled before the (pseudo-)inverse: parameters of very
    different scales (a far plane of hundreds of metres beside angles) would otherwise fall under rcond and
    get a variance of ~0. ``full_rank``: ``_rank``'s (result, live candidates, their inverse)."""
    p = len(free)
    cs = _column_norms(np.diag(N_keep)[free])
    cs = np.where(cs > 0, cs, 1.0)
    full, live_cand, inv_cand = full_rank
    if not p:
        return np.zeros((0, 0))
    if full is not None and rank_free == p and same_as_all:
        # Full rank, every eigenvalue of the scaled matrix above 1e-10 of the largest (``_full_rank``): the
        # pseudo-inverse (rcond 1e-12) would cut nothing, so it is the inverse, computed directly.
        # The candidates' inverse where their live columns are the free ones: the same matrix, the same numbers.
        same = inv_cand is not None and np.array_equal(live_cand, free)
        Ninv = inv_cand if same else np.linalg.inv(N_keep[np.ix_(free, free)] / np.outer(cs, cs))
        return sigma2 * (0.5 * (Ninv + Ninv.T)) / np.outer(cs, cs)
    return scaled_covariance(N_keep[np.ix_(free, free)], sigma2)


def _status(layout, theta, ok, code, stddev: dict):
    """(ok, reason, warnings, stddev): an invalid camera is never reported as converged, and a fit that did
    not converge gives no standard deviations."""
    warnings = []
    reason = REASONS[int(code)]
    if not bool(ok):
        warnings.append(f"the solver stopped without converging ({reason}).")
    invalid = invalid_parameters(layout, np.asarray(theta))
    if invalid:
        # A frustum with l ≥ r or b ≥ t (a non-positive focal length), a negative IPD or a non-finite value
        # is no camera: never reported as converged, whatever the solver's step test said.
        ok = False
        reason = "invalid result: " + "; ".join(invalid)
        warnings.append(f"the fit is not valid ({'; '.join(invalid)}); it is reported as not converged.")
    if not bool(ok):
        stddev = {k: None for k in stddev}
        warnings.append("standard deviations are not given: they mean nothing where the fit did not converge.")
    return ok, reason, warnings, stddev


def observation_points(structure, points, T_rig, E_off) -> np.ndarray:
    """(M, 3) each observed point in its eye's frame under the fitted rig."""
    image_eye, image_pose, obs_point, obs_image = structure_arrays(structure)
    E = (np.asarray(E_off)[image_eye] @ np.asarray(T_rig)[image_pose])[obs_image]
    X = np.asarray(points)[obs_point]
    return np.einsum("nij,nj->ni", E[:, :3, :3], X) + E[:, :3, 3]


def observations_unseen(structure, points, model: FitModel, layout: Layout, theta, T_rig, E_off) -> np.ndarray:
    """(M,) whether the fitted model cannot see each observed point: behind its eye (depth −z not > 0), or for a
    wide lens outside its valid region (``lens_project``'s mask), where its pixel means nothing."""
    p = observation_points(structure, points, T_rig, E_off)
    if model.distortion not in WIDE_LENSES:
        with np.errstate(all="ignore"):
            return ~(-p[:, 2] > 0)
    image_eye, _, _, obs_image = structure_arrays(structure)
    rows = np.array(layout.dist)[np.array(layout.eye_dist)[np.asarray(image_eye)[obs_image]]]
    return ~np.asarray(_lens_valid(model.distortion, np.asarray(theta)[rows], p))


@functools.partial(jax.jit, static_argnums=0)
def _lens_valid(lens: str, terms, p):
    """``lens_project``'s valid mask, one program (eager, its dozens of operations would each be dispatched)."""
    return lens_project(lens, terms, p)[2]


def _points_behind_warning(model, unseen) -> list[str]:
    """The warning on the observed points the fitted model cannot see (``observations_unseen``)."""
    n = int(np.sum(unseen))
    where = f", outside the {model.distortion} lens' valid region," if model.distortion in WIDE_LENSES else ""
    return [f"{n} observed points lie behind their eye{where} in the fitted model."] if n else []


def _make_result(problem, model, layout, solver, theta, qref, ok, steps, code, blocks):
    st = problem.structure
    theta = np.asarray(theta)
    free = layout.free_index
    if blocks is None:
        blocks = _blocks_of(theta, qref, problem, layout, model)
    blocks = ReportBlocks(*blocks)
    T_rig, E_off = np.asarray(blocks.T_rig), np.asarray(blocks.E)
    poses = tuple(np.asarray(a) for a in blocks.poses)
    rows = _residual_rows(problem, np.asarray(blocks.residuals))
    outliers = _outliers(rows, model, problem.weights is not None)
    normals = ReportNormals(*blocks.normals)
    N_all, N_keep = (None if a is None else np.asarray(a) for a in (normals.all, normals.keep))
    N_keep = N_all if N_keep is None or not len(outliers) else N_keep
    (rank, unident, combos), rank_free, full_rank = _rank(blocks, rows, N_all, layout, model, st)
    sigma2 = _noise(rows, outliers, model, rank_free, 2 * st.n_obs)
    cov = _covariance(N_keep, N_keep is N_all, free, sigma2, full_rank, rank_free)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None)) if len(free) else np.zeros(0)
    not_seen = set(unident)
    stddev = {}
    for i, v in zip(free.tolist(), sd.tolist()):
        stddev[layout.names[i]] = None if layout.names[i] in not_seen else v
    ok, reason, warnings, stddev = _status(layout, theta, ok, code, stddev)
    unseen = observations_unseen(st, problem.points, model, layout, theta, T_rig, E_off)
    warnings += _points_behind_warning(model, unseen)
    return FitResult(layout, st, model, solver, np.asarray(theta), np.asarray(qref), bool(ok), int(steps),
                     reason, rows.res_px, rows.rms, float(np.sum(rows.r ** 2)), sigma2, cov, stddev, rank, len(free),
                     unident, combos, outliers, warnings, T_rig, E_off, opencv_poses=poses, unseen=unseen)


def _opencv_lens(res, eye: int) -> dict:
    """An eye's lens as a calibration file gives it: ``dist``, OpenCV's coefficients (5 zeros without distortion;
    a wide lens' ``OPENCV_D``: cv2.fisheye's k1–k4, cv2.omnidir's k1 k2 p1 p2 with ``xi``, EUCM's α β, the double
    sphere's ξ α); a wide lens also gives ``lens``, its terms by name."""
    lay, lens = res.layout, res.model.distortion
    if lay.dist is None:
        return dict(dist=[0.0] * 5)
    terms = [float(res.theta[i]) for i in lay.dist[lay.eye_dist[eye]]][:N_DIST[lens]]
    if lens not in WIDE_LENSES:
        return dict(dist=terms)
    named = dict(zip(lens_slots(lens), terms))
    out = dict(dist=[named[n] for n in OPENCV_D[lens]], lens=named)
    return {**out, "xi": named["xi"]} if lens == "omnidir" else out


def _frustum_of(res, g):
    row = res.layout.frustum[g]
    tl, tr, td, tu, n, f = (res.theta[i] for i in row)
    an = -n
    return dict(l=tl * an, r=tr * an, b=td * an, t=tu * an, n=n, f=f)


def _right_from_left_opencv(T_right_left):
    """OpenCV's (R, T) of stereoCalibrate (right camera from left) of the seed-axes T_right_left: F·R·F, F·t."""
    R_cv, t_cv = eye_to_opencv_frame(T_right_left)
    return R_cv @ OPENCV_FLIP, t_cv


def result_to_dict(res) -> dict:
    """RESULT.json (documented in docs/formats.md)."""
    lay, st = res.layout, res.structure
    W, H = st.image_size
    T_rig, E = res.T_rig, res.E_offsets
    eyes_present = st.eyes_present
    P = st.n_poses
    poses = res.opencv_poses
    if poses is None:   # a FitResult assembled by hand
        poses = _poses_of(jnp.asarray(T_rig), jnp.asarray(E))
    rv, tv, centres, quats = (np.asarray(a) for a in poses)   # eye e at pose k: e·P + k; rig pose k: 3P + k
    eyes_out = {}
    for j, e in enumerate(eyes_present):
        name = EYE_NAMES[e]
        g = lay.eye_group[e]
        fr = _frustum_of(res, g)
        tans = np.array([res.theta[i] for i in lay.frustum[g][:4]])
        K = np.asarray(tangents_to_k(tans, W, H))
        fov = dict(angle_left=float(np.arctan(tans[0])), angle_right=float(np.arctan(tans[1])),
                   angle_up=float(np.arctan(tans[3])), angle_down=float(np.arctan(tans[2])))
        per_pose = [dict(rvec=rv[e * P + k].tolist(), tvec=tv[e * P + k].tolist(),
                         position=centres[e * P + k].tolist(), quaternion_wxyz=quats[e * P + k].tolist())
                    for k in range(P)]
        eyes_out[name] = dict(fov=fov, frustum={k: float(v) for k, v in fr.items()},
                              opencv=dict(K=K.tolist(), **_opencv_lens(res, e), poses=per_pose))
    # Rig poses: the cyclopean eye (for "free": midpoint of the eye centres, left eye's orientation).
    rig = []
    for k in range(P):
        c = centres[3 * P + k]
        if lay.stereo == "free":
            c = (c + centres[1 * P + k]) / 2
        rig.append(dict(position=c.tolist(), quaternion_wxyz=quats[3 * P + k].tolist()))
    out = dict(
        status=dict(converged=res.converged, iterations=res.iterations, reason=res.reason, solver=res.solver,
                    start=res.start, warnings=res.warnings),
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
        Rcv, Tcv = _right_from_left_opencv(np.asarray(E[1], np.float64))
        out["ipd"] = float(np.linalg.norm(E[1][:3, 3]))
        out["stereo_opencv"] = dict(R=Rcv.tolist(), T=Tcv.tolist())
    if lay.stereo in ("ipd",) and set(eyes_present) == {0, 1}:
        Rcv, Tcv = _right_from_left_opencv(np.asarray(E[1] @ np.linalg.inv(E[0]), np.float64))
        out["stereo_opencv"] = dict(R=Rcv.tolist(), T=Tcv.tolist())
    return out


