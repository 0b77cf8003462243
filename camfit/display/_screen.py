"""Model "screen": one screen per eye name, rigid in the head frame and shared by every wearing (8 dof), and one
eye centre per unit (3 dof); or, with the screens given, the eye centres alone (with a prior from the wearings the
screens were fitted on). Starts: per-unit frustum fits (``_units``) for the screens, a linear solve per eye centre
(``_model.eye_start_fn``); the fit: ``_solve.screen_solve_fn`` on camfit's engine."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..camera._pixels import flip_pixels
from ..geometry._quaternion import quat_canonical, quat_exp, quat_multiply, quat_normalize, quat_to_matrix
from . import _model as dm
from . import _solve
from ._alignments import Unit, bucket, check_count, mirror_error, pad_units
from ._formats import EYE_NAMES, DisplayScreen, make_eye
from ._statistics import EyesFit, Stats, keep_rows, rms, stats
from ._units import MIN_ALIGNMENTS, solve_units, unit_starts

MIN_SCREEN_EYE = 2            # 3 unknowns per eye centre, 2 equations per alignment
MIN_EYE_SPREAD = 0.001        # m, added in quadrature to the wearings' eye spread (the prior)
DEFAULT_EYE_SPREAD = 0.01     # m, the prior's spread when the screen saw one wearing only
MIN_PIXEL_SIGMA = 0.1         # px, floor of the screen fit's noise estimate
INV_DISTANCE_START = 0.5      # 1/m, the screens' start when the wearings cannot place them (eyes at one place)
INV_DISTANCE_RANGE = (0.02, 20.0)   # 1/m, a linear start outside it is taken for that case
MIRROR_RMS = 0.05             # × the display's smaller side: an eye fit this bad with fixed screens tries the mirror
MIRROR_GAIN = 0.25            # … and the mirror image fitting this much better means the wrong pixel convention


class ScreenStart(NamedTuple):
    rows: np.ndarray              # (S, 8) dm.SCREEN_NAMES, δ = 0
    qrefs: np.ndarray             # (S, 4)
    anchors: np.ndarray           # (S, 3) the reference points a
    positions: dict               # unit index → its eye centre, for the units the start fitted (≥ 6 alignments)


def _mean_quaternion(qs):
    qs = np.asarray(qs, dtype=np.float64)
    s = np.where(qs @ qs[0] < 0, -1.0, 1.0)
    m = (qs * s[:, None]).mean(0)
    return m / np.linalg.norm(m)


def _screen_row(e, tans, R_s):
    """(t_a, ι) of one screen from its units' eye centres e (n, 3) and tangents (n, 4) in its axes R_s."""
    a = e.mean(0)
    Q = (e - a) @ R_s                                     # Rᵀ(e − a) per unit
    lat = Q[:, [0, 0, 1, 1]]
    # t_a − ι·(q_lat + t·q_z) = t for each unit and edge: 4 + 1 unknowns, linear.
    A = np.zeros((4 * len(e), 5))
    A[:, :4] = np.tile(np.eye(4), (len(e), 1))
    A[:, 4] = -(lat + tans * Q[:, 2:3]).reshape(-1)
    inv = INV_DISTANCE_START
    if np.linalg.norm(A[:, 4]) > 1e-9:
        sol = np.linalg.lstsq(A, tans.reshape(-1), rcond=None)[0]
        if INV_DISTANCE_RANGE[0] <= sol[4] <= INV_DISTANCE_RANGE[1]:
            inv = float(sol[4])
    return np.mean(tans + inv * (lat + tans * Q[:, 2:3]), 0), inv, a


def screen_starts(units, eye_names, size, convention, loss, scale, warnings) -> ScreenStart:
    """Each screen's row, q_ref and reference point from per-unit frustum fits of the units with ≥ 6 alignments
    (all in one vmapped call), and those units' eye centres."""
    big = [k for k, u in enumerate(units) if len(u.X) >= MIN_ALIGNMENTS]
    start = unit_starts([units[k] for k in big], size, convention, True, warnings)
    th = solve_units(start, size, False, loss, scale).theta
    qs_all = np.asarray(quat_multiply(jnp.asarray(start.qref), quat_exp(jnp.asarray(th[:, 3:6]))))
    S = len(eye_names)
    rows, qrefs, anchors = np.zeros((S, 8)), np.zeros((S, 4)), np.zeros((S, 3))
    for s, eye in enumerate(eye_names):
        sel = [j for j, k in enumerate(big) if units[k].eye == eye]
        qrefs[s] = _mean_quaternion(qs_all[sel])
        t_a, inv, anchors[s] = _screen_row(th[sel, 0:3], th[sel, 6:10], np.asarray(quat_to_matrix(jnp.asarray(qrefs[s]))))
        rows[s] = np.concatenate([np.zeros(3), t_a, [inv]])
    return ScreenStart(rows, qrefs, anchors, {k: th[j, 0:3] for j, k in enumerate(big)})


def _check_counts(units, eye_names, screens_given) -> None:
    for u in units:
        check_count(u, MIN_SCREEN_EYE, "screen", "3 unknowns of the eye centre, 2 equations per alignment")
    if screens_given is not None:
        missing = [e for e in eye_names if e not in screens_given]
        if missing:
            raise ValueError(f"argument `screen` has no screen for eye {missing[0]!r}, which the sessions name "
                             f"(it has {', '.join(map(repr, screens_given))}).")
        return
    for e in eye_names:
        us = [u for u in units if u.eye == e]
        if not any(len(u.X) >= MIN_ALIGNMENTS for u in us):
            raise ValueError(f"argument `sessions`: no session has 6 alignments for the {e!r} eye, which the "
                             "screen's linear start needs (or pass `screen=` from a previous calibration).")
        need, have = 8 + 3 * len(us), 2 * sum(len(u.X) for u in us)
        if have < need:
            raise ValueError(f"argument `sessions` has {have // 2} alignments for the {e!r} eye; model 'screen' "
                             f"needs at least {(need + 1) // 2} ({need} unknowns, 2 equations per alignment).")


def _eye_starts(size, start: ScreenStart, unit_screen, X, uv, w):
    """``dm.eye_start_fn`` over the units, padded to a power of two (fewer compilations)."""
    U = len(X)
    idx = np.arange(bucket(U, 1)) % U
    R = dm.screen_matrix_rotation(start.rows, start.qrefs)[unit_screen][idx]
    us = unit_screen[idx]
    out = dm.eye_start_fn(size)(R, start.anchors[us], start.rows[us, 3:7], start.rows[us, 7], X[idx], uv[idx],
                                w[idx])
    return np.asarray(out.position)[:U], np.asarray(out.conditioning)[:U]


def _start_positions(units, size, start: ScreenStart, unit_screen, X, uv, w):
    """Every unit's start eye centre: the screen start's fit, else the linear solve for its screen."""
    e0, cond = _eye_starts(size, start, unit_screen, X, uv, w)
    for k, u in enumerate(units):
        if k not in start.positions and (cond[k] <= 1e-9 or not np.all(np.isfinite(e0[k]))):
            raise ValueError(f"argument `{u.name}`: all alignments lie on one ray from the eye, which cannot fix "
                             "the eye's position; align points in other directions.")
    return np.stack([start.positions.get(k, e0[k]) for k in range(len(units))])


def _eye_prior(units, screens_given):
    """(prior (U, 3), centre (U, 3), σ_px or None): the given screens' Gaussian prior on each eye centre, in
    screen axes (σ_px: the noise the screen fit measured, when every unit has the prior)."""
    U = len(units)
    prior, centre = np.zeros((U, 3)), np.zeros((U, 3))
    for k, u in enumerate(units):
        sc = screens_given[u.eye]
        if sc.eye_spread is not None:
            prior[k], centre[k] = sc.pixel_sigma / np.asarray(sc.eye_spread), sc.eye_mean
    sigma_px = max(screens_given[u.eye].pixel_sigma for u in units) if np.all(prior > 0) else None
    return prior, centre, sigma_px


def _solve_screen(size, S, fixed, rows, positions, data: dm.ScreenData, loss, scale):
    theta0 = positions.reshape(-1) if fixed else np.concatenate([rows.reshape(-1), positions.reshape(-1)])
    sol = _solve.screen_solve_fn(size, S, fixed)(jnp.asarray(theta0), data, dm.LOSS_CODES[loss], scale)
    sol = jax.tree.map(np.asarray, sol)
    return sol, jax.tree.map(np.asarray, dm.screen_outputs_fn(size, S, fixed)(jnp.asarray(sol.theta), data))


def _screen_stats(out: dm.ScreenOutputs, theta, data: dm.ScreenData, R_units, names, loss, scale, sigma_px) -> Stats:
    keep = keep_rows(out.residuals, data.w, loss, scale)
    if sigma_px is None:
        return stats(out.jacobian[: len(keep)], out.residuals.reshape(-1), names, keep)
    # With the prior rows, and the noise the screen fit measured (a few alignments cannot tell it).
    q_rows = (np.einsum("uji,uj->ui", R_units, theta.reshape(-1, 3) - data.centre) * data.prior).reshape(-1)
    keep_all = np.concatenate([keep, np.ones(len(q_rows), bool)])
    return stats(out.jacobian, np.concatenate([out.residuals.reshape(-1), q_rows]), names, keep_all,
                 sigma2=sigma_px ** 2)


def _mirror_test(units, size, convention, S, start: ScreenStart, unit_screen, data: dm.ScreenData, loss, scale,
                 rms_all) -> None:
    """With fixed screens a wrong pixel convention cannot be fitted by moving the eye: try the mirror image."""
    worst = max(rms_all)
    if worst <= MIRROR_RMS * min(size):
        return
    flipped = [Unit(u.session, u.eye, u.X, flip_pixels(u.uv, size[1])) for u in units]
    Xf, uvf, wf = pad_units(flipped)
    ef, _ = _eye_starts(size, start, unit_screen, Xf, uvf, wf)
    data_f = data._replace(X=jnp.asarray(Xf), uv=jnp.asarray(uvf), w=jnp.asarray(wf))
    _, out = _solve_screen(size, S, True, start.rows, ef, data_f, loss, scale)
    rms_f = max(rms(out.residuals[k, :len(u.X)]) for k, u in enumerate(units))
    if rms_f < MIRROR_GAIN * worst:
        raise mirror_error(units[int(np.argmax(rms_all))], convention)


def _fitted_screens(units, eye_names, size, start: ScreenStart, theta, residuals, st: Stats, warnings) -> dict:
    """The fitted ``DisplayScreen`` per eye name, with the prior a later re-calibration takes from its wearings."""
    S = len(eye_names)
    screens = {}
    for s, e in enumerate(eye_names):
        row = theta[8 * s: 8 * s + 8]
        qs = np.asarray(quat_canonical(quat_normalize(quat_multiply(jnp.asarray(start.qrefs[s]),
                                                                    quat_exp(jnp.asarray(row[0:3]))))))
        ssd = {n: st.stddev[f"screen.{e}.{n}"] for n in dm.SCREEN_NAMES}
        iv = row[7]
        ssd["distance"] = None if ssd["inverse_distance"] is None or iv <= 0 else ssd["inverse_distance"] / iv ** 2
        sel = [k for k, u in enumerate(units) if u.eye == e]
        pos = theta[8 * S:].reshape(-1, 3)[sel]
        R_e = np.asarray(quat_to_matrix(jnp.asarray(qs)))
        spread = np.sqrt(np.var((pos - pos.mean(0)) @ R_e, axis=0, ddof=1) + MIN_EYE_SPREAD ** 2) \
            if len(sel) > 1 else np.full(3, DEFAULT_EYE_SPREAD)
        comp = np.concatenate([residuals[k, :len(units[k].X)].reshape(-1) for k in sel])
        sigma = max(float(1.4826 * np.median(np.abs(comp))), MIN_PIXEL_SIGMA)
        screens[e] = DisplayScreen(e, size, start.anchors[s].copy(), qs, row[3:7].copy(), float(iv), ssd,
                                   pos.mean(0), spread, sigma)
        if iv <= 0:
            warnings.append(f"screen {e!r}: the fitted screen lies at or beyond infinity (inverse distance "
                            f"{iv:.3g} 1/m); the eye positions do not differ enough to place it.")
    if any(n.endswith("inverse_distance") for n in st.unidentifiable):
        warnings.append("the screen distance is not identifiable from these sessions: every session's eye sits "
                        "at the same place (see `unidentifiable`).")
    return screens


def _given_start(eye_names, screens_given) -> ScreenStart:
    rows = np.stack([screens_given[e].params() for e in eye_names])
    qrefs = np.stack([screens_given[e].quaternion_wxyz for e in eye_names])
    return ScreenStart(rows, qrefs, np.stack([screens_given[e].reference_eye for e in eye_names]), {})


def fit_screen(units, size, convention, screens_given, loss, scale, eye_prior=True) -> EyesFit:
    """Model "screen" (``screens_given``: a ``DisplayScreen`` per eye name, held fixed; None fits them)."""
    eye_names = sorted({u.eye for u in units}, key=EYE_NAMES.index)
    fixed = screens_given is not None
    _check_counts(units, eye_names, screens_given)
    S, U, warnings = len(eye_names), len(units), []
    unit_screen = np.array([eye_names.index(u.eye) for u in units])
    start = _given_start(eye_names, screens_given) if fixed else \
        screen_starts(units, eye_names, size, convention, loss, scale, warnings)
    X, uv, w = pad_units(units)
    positions = _start_positions(units, size, start, unit_screen, X, uv, w)
    prior, centre, sigma_px = np.zeros((U, 3)), np.zeros((U, 3)), None
    if fixed and eye_prior:
        prior, centre, sigma_px = _eye_prior(units, screens_given)
        if sigma_px is not None:
            positions = centre.copy()     # the prior's centre is the better start for a few alignments
    data = dm.ScreenData(*(jnp.asarray(a) for a in (start.rows, start.qrefs, start.anchors, unit_screen, X, uv, w,
                                                     prior, centre)))
    sol, out = _solve_screen(size, S, fixed, start.rows, positions, data, loss, scale)
    names = [] if fixed else [f"screen.{e}.{n}" for e in eye_names for n in dm.SCREEN_NAMES]
    names += [f"{u.name}.position.{c}" for u in units for c in "xyz"]
    R_units = dm.screen_matrix_rotation(start.rows, start.qrefs)[unit_screen]
    st = _screen_stats(out, sol.theta, data, R_units, names, loss, scale, sigma_px)
    eyes, rms_all = [], []
    for k, u in enumerate(units):
        res = out.residuals[k, :len(u.X)]
        rms_all.append(rms(res))
        c = out.cameras
        eyes.append(make_eye(c.P[k], c.T_eye_head[k], c.K[k], c.tangents[k], 0.0, c.distance[k], size, convention,
                             rms=rms_all[-1], converged=bool(sol.converged), iterations=int(sol.steps),
                             stddev={f"position.{a}": st.stddev[f"{u.name}.position.{a}"] for a in "xyz"},
                             residuals=res))
    if fixed:
        _mirror_test(units, size, convention, S, start, unit_screen, data, loss, scale, rms_all)
        screens_out = dict(screens_given)
    else:
        screens_out = _fitted_screens(units, eye_names, size, start, sol.theta, out.residuals, st, warnings)
    off = 0 if fixed else 8 * S

    def position_cov(i, j):
        ix = np.r_[off + 3 * i: off + 3 * i + 3, off + 3 * j: off + 3 * j + 3]
        return st.cov[np.ix_(ix, ix)]

    return EyesFit(eyes, st.rank, len(names), st.unidentifiable, st.null_combinations, warnings, position_cov,
                   screens_out)
