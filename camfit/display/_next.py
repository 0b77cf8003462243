"""The next alignment: which screen pixel and depth, asked of the wearer next, shrinks a display calibration's
mean projection uncertainty most (issue 37; ``camfit.calib.next_view``'s rule for chessboards).

A hypothetical alignment is the crosshair at pixel u with the tracked point at depth d along the eye's axis,
where the fitted eye puts it (``points_under``): its predicted pixel is u, so it adds only its two Jacobian
rows Jₕ at the current optimum (no pixels, no re-fit). The fit's covariance C = σ²(JᵀJ)⁺ (``_statistics``,
as the fit reports it) becomes, by the Sherman–Morrison–Woodbury identity (``numerics.rank_update``),

    C' = C − C Jₕᵀ (σ² I₂ + Jₕ C Jₕᵀ)⁻¹ Jₕ C,

σ² the fit's pixel variance. A candidate's score is the mean, over the session's eyes and a grid of pixels
(``EVAL_GRID``) at the working depths, of the projection's 1σ in its worst direction, √λmax(G C' Gᵀ), with G
the pixel's Jacobian of the point the fitted eye sees there. ``n`` > 1 picks greedily, each pick updating C.

Models: "frustum" (each eye and session on its own: an alignment informs its eye only) and "screen" (with the
screens fitted, an alignment also informs the screen every wearing shares; with ``screen=`` given, the eye
centres alone, with the prior of ``calibrate_display(..., eye_prior=True)``). "dlt" is refused: a calibration
does not say whether SPAAM's algebraic DLT was refined, and the algebraic estimate's spread is not σ²(JᵀJ)⁻¹.
A ``DisplayCalibration`` keeps no alignments, so the sessions it was fitted on are passed again.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..camera._pixels import flip_pixels
from ..geometry._quaternion import quat_from_matrix
from ..numerics import propagate_covariance, rank_update
from . import _model as dm
from ._alignments import pad_units, read_sessions
from ._formats import EYE_NAMES, DisplayCalibration, DisplayEye
from ._screen import _eye_prior, _screen_stats
from ._statistics import keep_rows, stats

MODELS = ("frustum", "screen")
CANDIDATE_GRID = (7, 5)          # columns, rows: default candidate pixels (cell centres) …
DEPTH_QUANTILES = (0.0, 0.5, 1.0)   # … at these quantiles of the depths of the eye's own alignments
EVAL_GRID = (8, 6)               # columns, rows: the pixels (cell centres) whose mean uncertainty is lowered
SAME_RESIDUAL_PX = 1e-4          # the sessions reproduce the calibration's residuals to this: they are its data


class NextAlignment(NamedTuple):
    """``next_alignment``'s answer, best first: ``eyes`` (n,) the eye to align, ``pixels`` (n, 2) the crosshair
    (the calibration's pixel convention), ``depths`` (n,) the target's depth along the eye's axis [m],
    ``points`` (n, 3) where the fitted eye puts it (head frame), ``mean_stddev_px`` (n,) the mean projection
    uncertainty [px] after adding the alignments up to each, ``current_px`` the mean before."""

    eyes: tuple
    pixels: np.ndarray
    depths: np.ndarray
    points: np.ndarray
    mean_stddev_px: np.ndarray
    current_px: float


class Linearized(NamedTuple):
    """A session's projections linearised at the optimum: ``cov`` (P, P) the covariance of the parameters they
    depend on, ``sigma2`` (E,) each eye's pixel variance, ``eyes`` (E,) the session's ``DisplayEye``s and names,
    ``jacobian``: head-frame points (E, N, 3), each eye's own, → their pixels' Jacobians (E, N, 2, P)."""

    cov: np.ndarray
    sigma2: np.ndarray
    eyes: list
    names: tuple
    jacobian: Callable


def next_alignment(calibration, candidates=None, *, sessions, n: int = 1, session: int = -1, eye=None,
                   depths=None, eye_prior: bool = True) -> NextAlignment:
    """The ``n`` alignments among ``candidates`` that most shrink the mean projection uncertainty of one
    session's eyes (the module docstring), best first, greedily.

    ``calibration``: a ``calibrate_display`` result of model "frustum" or "screen"; ``sessions`` the sessions it
    was fitted on (``eye_prior`` as was given to it). ``session``: the wearing to extend (default the last);
    ``eye``: one of its eye names, or None for each of them. ``candidates`` (C, 3): [u, v, depth] rows, pixels in
    the calibration's convention, depth in metres along the eye's axis, tried for each eye; None: the cell
    centres of a ``CANDIDATE_GRID`` over the display at ``depths``. ``depths``: the working depths of the
    candidates and of the evaluation grid; None: ``DEPTH_QUANTILES`` of each eye's alignments' depths."""
    if int(n) < 1:
        raise ValueError(f"argument `n` must be at least 1, got {n}.")
    pb = _problem(calibration, sessions, candidates, session, eye, depths, eye_prior)
    C, s2, scores, best = jnp.asarray(pb.lin.cov), jnp.asarray(pb.sigma2), [], []
    current = float(mean_stddev(C, pb.G))
    for _ in range(int(n)):
        s = np.asarray(_scores(C, pb.Jc, s2, pb.G))
        b = int(np.argmin(np.where(np.isfinite(s), s, np.inf)))
        best.append(b)
        scores.append(s[b])
        C = rank_update(C, pb.Jc[b], s2[b])
    return NextAlignment(tuple(pb.lin.names[pb.eye_of[b]] for b in best), pb.candidates[best, :2],
                         pb.candidates[best, 2], pb.points[best], np.asarray(scores), current)


class _Problem(NamedTuple):
    lin: Linearized
    G: jnp.ndarray             # (E·M, 2, P) the evaluation points' Jacobians
    Jc: jnp.ndarray            # (K, 2, P) each candidate's rows, the picked eyes' candidates one after another
    sigma2: np.ndarray         # (K,) each candidate's pixel variance (its eye's)
    eye_of: np.ndarray         # (K,) each candidate's eye (index into lin.names)
    candidates: np.ndarray     # (K, 3) [u, v, depth]
    points: np.ndarray         # (K, 3) head frame


def _problem(calibration, sessions, candidates, session, eye, depths, eye_prior) -> _Problem:
    """What ``next_alignment`` ranks: the linearised session, its evaluation grid and the candidates."""
    lin = linearize(calibration, sessions, session=session, eye_prior=eye_prior)
    E = len(lin.names)
    picked = list(range(E)) if eye is None else [_eye_index(lin.names, eye)]
    size = tuple(calibration.image_size)
    work = [_working_depths(lin.eyes[k], sessions, session, lin.names[k], depths) for k in range(E)]
    ev = np.stack([points_under(lin.eyes[k], _cell_centres(size, EVAL_GRID, work[k]),
                                _cell_depths(EVAL_GRID, work[k])) for k in range(E)])
    cand = np.stack([_candidates(candidates, size, work[k]) for k in picked])
    pts = np.stack([points_under(lin.eyes[k], c[:, :2], c[:, 2]) for k, c in zip(picked, cand)])
    G, Jc = _jacobians(lin, ev, picked, pts)
    K = pts.shape[1]
    return _Problem(lin, G, Jc, np.repeat(lin.sigma2[picked], K), np.repeat(picked, K), cand.reshape(-1, 3),
                    pts.reshape(-1, 3))


def mean_stddev(C, G):
    """The mean over pixels of the worst-direction 1σ √λmax(G C Gᵀ) [px], G (M, 2, P) their Jacobians."""
    cov = propagate_covariance(G, C)
    return jnp.mean(jnp.sqrt(jnp.maximum(jnp.linalg.eigvalsh(cov)[..., -1], 0.0)))


@jax.jit
def _scores(C, Jc, s2, G):
    """The mean uncertainty with each candidate's rows Jc (K, 2, P) added, (K,)."""
    return jax.vmap(lambda J, s: mean_stddev(rank_update(C, J, s), G))(Jc, s2)


def _jacobians(lin: Linearized, ev, picked, pts):
    """The evaluation points' Jacobians G (E·M, 2, P) and the candidates' rows Jc (len(picked)·K, 2, P), in one
    call (one compiled shape): each eye's points through its own eye."""
    M, P = ev.shape[1], lin.cov.shape[0]
    cand = np.repeat(pts[:1], len(lin.names), 0)      # the eyes not picked: rows computed and dropped
    cand[picked] = pts
    J = lin.jacobian(np.concatenate([ev, cand], 1))
    return jnp.asarray(J[:, :M].reshape(-1, 2, P)), jnp.asarray(J[picked, M:].reshape(-1, 2, P))


def points_under(eye: DisplayEye, pixels, depths) -> np.ndarray:
    """(N, 3) head-frame points that ``eye`` sees under ``pixels`` (N, 2; its pixel convention) at ``depths``
    (N,) along its axis [m]: X = Rᵀ(d·K⁻¹[u, v, 1] − t), OpenCV's camera of the eye."""
    uv = np.asarray(pixels, np.float64)
    if eye.pixel_convention != "opencv":
        uv = flip_pixels(uv, eye.image_size[1])
    ray = np.linalg.solve(eye.K, np.column_stack([uv, np.ones(len(uv))]).T).T
    return (ray * np.asarray(depths, np.float64)[:, None] - eye.tvec) @ eye.R


def linearize(calibration, sessions, *, session: int = -1, eye_prior: bool = True) -> Linearized:
    """The ``Linearized`` projections of ``calibration``'s session ``session`` (checked against ``sessions``)."""
    if not isinstance(calibration, DisplayCalibration):
        raise ValueError(f"argument `calibration` must be a DisplayCalibration, got {type(calibration).__name__}.")
    if calibration.model not in MODELS:
        raise ValueError(f"argument `calibration` is of model {calibration.model!r}; next_alignment supports "
                         f"{' and '.join(map(repr, MODELS))} (the algebraic DLT's spread is not σ²(JᵀJ)⁻¹).")
    if isinstance(sessions, (list, tuple)) and len(sessions) != len(calibration.sessions):
        raise ValueError(f"argument `sessions` has {len(sessions)} sessions, but `calibration` was fitted on "
                         f"{len(calibration.sessions)}.")
    units = read_sessions(sessions, calibration.image_size[1], calibration.pixel_convention)
    i = _session_index(session, len(calibration.sessions))
    for u in units:
        e = calibration.sessions[u.session].get(u.eye)
        if e is None or e.n_alignments != len(u.X):
            raise ValueError(f"argument `{u.name}` is not the alignments `calibration` was fitted on.")
    if calibration.model == "frustum":
        return _unit_linearized(calibration, [u for u in units if u.session == i])
    return _screen_linearized(calibration, units, i, eye_prior)


def _unit_linearized(cal: DisplayCalibration, units) -> Linearized:
    """Model "frustum": the session's eyes, each its own 10 parameters (δ = 0 on its fitted rotation)."""
    eyes = [cal.sessions[u.session][u.eye] for u in units]
    theta = np.stack([np.concatenate([e.eye_position, np.zeros(3), e.frustum[:4] / -e.frustum[4]]) for e in eyes])
    qref = np.stack([np.asarray(quat_from_matrix(jnp.asarray(e.T_eye_head[:3, :3].T))) for e in eyes])
    X, uv, w = pad_units(units)
    out = jax.tree.map(np.asarray, dm.unit_outputs_fn(tuple(cal.image_size), False)(theta, qref, X, uv, w))
    E, p = len(units), theta.shape[1]
    cov, s2 = np.zeros((E * p, E * p)), np.zeros(E)
    for k, u in enumerate(units):
        _check_residuals(out.residuals[k, :len(u.X)], eyes[k], u.name)
        args = (out.jacobian[k], out.residuals[k].reshape(-1), dm.UNIT_NAMES[:p],
                keep_rows(out.residuals[k], w[k], cal.loss, cal.loss_scale))
        C = stats(*args).cov
        cov[k * p:(k + 1) * p, k * p:(k + 1) * p] = C
        s2[k] = _sigma2(C, stats(*args, sigma2=1.0).cov)

    def chunk(points):
        J = np.asarray(dm.unit_outputs_fn(tuple(cal.image_size), False)(
            theta, qref, points, np.zeros(points.shape[:-1] + (2,)), np.ones(points.shape[:-1])).jacobian)
        full = np.zeros(points.shape[:2] + (2, E * p))
        for k in range(E):
            full[k, ..., k * p:(k + 1) * p] = J[k].reshape(points.shape[1], 2, p)
        return full

    return Linearized(cov, s2, eyes, tuple(u.eye for u in units), lambda pts: _in_chunks(chunk, pts, X.shape[1]))


def _screen_linearized(cal: DisplayCalibration, units, i: int, eye_prior: bool) -> Linearized:
    """Model "screen": every parameter of the fit (the screens unless fixed, every eye centre), since a new
    alignment of one wearing also moves the screens every wearing shares."""
    names = sorted({u.eye for u in units}, key=EYE_NAMES.index)
    sc = [cal.screens[e] for e in names]
    fixed, size, S = cal.screens_fixed, tuple(cal.image_size), len(names)
    unit_screen = np.array([names.index(u.eye) for u in units])
    positions = np.stack([cal.sessions[u.session][u.eye].eye_position for u in units])
    rows = np.stack([s.params() for s in sc])
    prior, centre, sigma_px = (_eye_prior(units, cal.screens) if fixed and eye_prior else
                               (np.zeros((len(units), 3)), np.zeros((len(units), 3)), None))
    if sigma_px is None:      # the fit's covariance counts the prior rows only with every eye's prior
        prior = np.zeros_like(prior)
    X, uv, w = pad_units(units)
    data = dm.ScreenData(*(jnp.asarray(a) for a in (rows, np.stack([s.quaternion_wxyz for s in sc]),
                                                     np.stack([s.reference_eye for s in sc]), unit_screen, X, uv, w,
                                                     prior, centre)))
    theta = positions.reshape(-1) if fixed else np.concatenate([rows.reshape(-1), positions.reshape(-1)])
    fn = dm.screen_outputs_fn(size, S, fixed)
    out = jax.tree.map(np.asarray, fn(jnp.asarray(theta), data))
    sel = [k for k, u in enumerate(units) if u.session == i]
    eyes = [cal.sessions[i][units[k].eye] for k in sel]
    for k in sel:
        _check_residuals(out.residuals[k, :len(units[k].X)], cal.sessions[i][units[k].eye], units[k].name)
    R_units = dm.screen_matrix_rotation(rows, np.asarray(data.qrefs))[unit_screen]
    # Its statistics read the centres alone for the prior's rows (zero rows without a prior): σ = 1 gives (JᵀJ)⁺.
    st = [_screen_stats(out, positions.reshape(-1), data, R_units, [str(j) for j in range(len(theta))], cal.loss,
                        cal.loss_scale, s) for s in (sigma_px, 1.0)]
    U = len(units)

    def chunk(points):
        Xs = np.repeat(points[:1], U, 0)      # the other wearings' rows are computed and dropped
        Xs[sel] = points
        d = data._replace(X=jnp.asarray(Xs), uv=jnp.zeros(Xs.shape[:-1] + (2,)), w=jnp.ones(Xs.shape[:-1]),
                          prior=jnp.zeros_like(data.prior))
        J = np.asarray(fn(jnp.asarray(theta), d).jacobian)[: U * Xs.shape[1] * 2]
        return J.reshape(U, Xs.shape[1], 2, len(theta))[sel]

    return Linearized(st[0].cov, np.full(len(sel), _sigma2(st[0].cov, st[1].cov)), eyes,
                      tuple(units[k].eye for k in sel), lambda pts: _in_chunks(chunk, pts, X.shape[1]))


def _in_chunks(fn, points, size: int):
    """``fn`` of points (E, N, 3) in chunks of ``size`` along N, the fit's own padded shape (its compiled
    program serves them), joined."""
    N = points.shape[1]
    padded = points[:, np.minimum(np.arange(-(-N // size) * size), N - 1)]
    return np.concatenate([fn(padded[:, j:j + size]) for j in range(0, padded.shape[1], size)], 1)[:, :N]


def _sigma2(C, C1) -> float:
    """σ² of a covariance C = σ²·C1 given C1 (the same rows with σ² = 1)."""
    return float(np.trace(C) / np.trace(C1))


def _check_residuals(res_cv, eye: DisplayEye, name: str) -> None:
    """Refuse sessions that are not the calibration's: its eyes must reproduce the residuals it reports."""
    res = res_cv if eye.pixel_convention == "opencv" else res_cv * np.array([1.0, -1.0])
    if not np.max(np.abs(res - eye.residuals_px), initial=0.0) <= SAME_RESIDUAL_PX:
        raise ValueError(f"argument `{name}` is not the alignments `calibration` was fitted on (its residuals "
                         "differ).")


def _session_index(session, n: int) -> int:
    if not isinstance(session, (int, np.integer)) or not -n <= session < n:
        raise ValueError(f"argument `session` must be an index into the calibration's {n} sessions, got "
                         f"{session!r}.")
    return int(session) % n


def _eye_index(names, eye) -> int:
    if eye not in names:
        raise ValueError(f"argument `eye` must be one of the session's eyes {', '.join(map(repr, names))}, got "
                         f"{eye!r}.")
    return names.index(eye)


def _working_depths(eye: DisplayEye, sessions, i, name, depths) -> np.ndarray:
    """The working depths: ``depths`` if given, else ``DEPTH_QUANTILES`` of the eye's alignments' depths (those in
    front of the fitted eye)."""
    if depths is not None:
        d = np.asarray(depths, np.float64).reshape(-1)
        if len(d) == 0 or not np.all(np.isfinite(d) & (d > 0)):
            raise ValueError("argument `depths` must hold one or more positive finite depths in metres.")
        return d
    X = np.asarray(sessions[i][name]["points"], np.float64)
    z = X @ eye.R[2] + eye.tvec[2]
    if not np.any(z > 0):
        raise ValueError(f"argument `calibration` puts every alignment of sessions[{i}]['{name}'] behind the eye: "
                         "a failed fit has no uncertainty to rank by (give `depths`, or add alignments).")
    return np.quantile(z[z > 0], DEPTH_QUANTILES)


def _cell_centres(size, grid, work) -> np.ndarray:
    """The cell centres of a ``grid`` (columns, rows) over the display (W, H), once per working depth, (M, 2)
    (the same set in either pixel convention)."""
    W, H = size
    nu, nv = grid
    uu, vv = np.meshgrid((np.arange(nu) + 0.5) * W / nu - 0.5, (np.arange(nv) + 0.5) * H / nv - 0.5)
    return np.tile(np.stack([uu.ravel(), vv.ravel()], -1), (len(work), 1))


def _cell_depths(grid, work) -> np.ndarray:
    return np.repeat(work, grid[0] * grid[1])


def _candidates(candidates, size, work) -> np.ndarray:
    """(C, 3) [u, v, depth] of ``candidates``, checked; None: ``CANDIDATE_GRID`` at the working depths."""
    if candidates is None:
        return np.column_stack([_cell_centres(size, CANDIDATE_GRID, work), _cell_depths(CANDIDATE_GRID, work)])
    c = np.asarray(candidates, np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0:
        raise ValueError(f"argument `candidates` must be an array (C, 3) of [u, v, depth] rows, got shape "
                         f"{c.shape}.")
    W, H = size
    ok = np.isfinite(c).all(1) & (c[:, 2] > 0) & (c[:, 0] >= -0.5) & (c[:, 0] <= W - 0.5) & (c[:, 1] >= -0.5) & \
        (c[:, 1] <= H - 0.5)
    if not ok.all():
        raise ValueError(f"argument `candidates[{int(np.argmin(ok))}]` must be a pixel on the {W}×{H} display and a "
                         "positive depth.")
    return c
