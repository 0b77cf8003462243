"""Experiment 1 — gimbal lock: fitting an eye's orientation near pitch ±90°.

An eye with known position and intrinsics sees N points; its orientation is
fitted from a start 20° away from the truth (the same start for every method)
with Levenberg–Marquardt (optimistix, the same tolerances), in two
parametrisations:

- yaw/pitch/roll (α, β, γ) of (3.19), R = R_y(α) R_x(β) R_z(γ), written here;
- camfit's: R = R_ref · Exp(δ) with δ a tangent increment (the fitter's own
  residuals, solver call and re-centring, `camfit.fit._model.residuals`,
  `camfit.fit._solvers.solve_least_squares`), R_ref the start;

and, as a third column, `camfit.fit_batch` as users call it: no start at all
(the fitter's linear start). Swept over the true pitch, with the yaw and
roll random. Reported: convergence rate (the solver says converged *and* the
orientation is within 0.1° of the truth), iterations, final orientation
error.

    python experiments/exp1_gimbal_lock.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time

import _common  # noqa: F401  (sets up jax float64, matplotlib Agg)
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import camfit
import data_synth
from camfit.fit._fit import _recentre, given_values
from camfit.fit._model import build_layout, residuals
from camfit.fit._solvers import default_tol, solve_least_squares

W, H = 1280, 960
N_POINTS = 30
SIGMA = 0.5
PERTURB_DEG = 20.0
SUCCESS_DEG = 0.1
MAX_STEPS = 200
E = np.array([0.3, 1.6, -0.2])


def make_trials(pitches_deg, n_trials, seed=0):
    rng = np.random.default_rng(seed)
    frustum = data_synth.camera_frustum(np.random.default_rng(1000 + seed))
    tans = frustum[:4] / -frustum[4]
    out = []
    for p in pitches_deg:
        for _ in range(n_trials):
            yaw, roll = rng.uniform(-np.pi, np.pi, 2)
            R = np.asarray(camfit.ypr_to_matrix(yaw, np.deg2rad(p), roll))
            T_we = np.eye(4)
            T_we[:3, :3], T_we[:3, 3] = R, E
            pts = data_synth.random_points(rng, N_POINTS, 0.9 * tans, (1.0, 4.0), T_we)
            T = np.asarray(camfit.eye_transform(E, R))
            pix = np.asarray(camfit.project(pts, T, frustum, (W, H)).pixels) + rng.normal(0, SIGMA, (N_POINTS, 2))
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            R0 = R @ np.asarray(camfit.rotvec_to_matrix(axis * np.deg2rad(PERTURB_DEG)))
            out.append(dict(pitch=p, yaw=yaw, roll=roll, R=R, R0=R0, pts=pts, pix=pix))
    return frustum, out


def angle_deg(R_est, R_true):
    return np.degrees(np.linalg.norm(np.asarray(camfit.matrix_to_rotvec(np.swapaxes(R_est, -1, -2) @ R_true)),
                                     axis=-1))


def _ypr_residual(frustum):
    fr = jnp.asarray(frustum)

    def fn(x, args):
        pts, pix = args
        R = camfit.ypr_to_matrix(x[0], x[1], x[2])
        T = camfit.eye_transform(jnp.asarray(E), R)
        return (camfit.project(pts, T, fr, (W, H)).pixels - pix).reshape(-1)

    return fn


def solve_ypr(frustum, trials, tol, solver):
    fn = _ypr_residual(frustum)
    cls = {"lm": optx.LevenbergMarquardt, "gn": optx.GaussNewton}[solver]

    def one(x0, pts, pix):
        sol = optx.least_squares(fn, cls(rtol=tol, atol=tol), x0, args=(pts, pix), max_steps=MAX_STEPS, throw=False)
        return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]

    x0 = []
    for t in trials:
        a = camfit.matrix_to_ypr(t["R0"])
        x0.append([float(a.yaw), float(a.pitch), float(a.roll)])
    x, ok, steps = jax.jit(jax.vmap(one))(jnp.asarray(x0), jnp.stack([t["pts"] for t in trials]),
                                          jnp.stack([t["pix"] for t in trials]))
    x = np.asarray(x)
    finite = np.all(np.isfinite(x), 1)
    xs = np.where(finite[:, None], x, 0.0)
    R_est = np.array(camfit.ypr_to_matrix(xs[:, 0], xs[:, 1], xs[:, 2]))
    R_est[~finite] = np.nan
    return R_est, np.asarray(ok) & finite, np.asarray(steps), x


def _model_and_structure(frustum, trial):
    tans = frustum[:4] / -frustum[4]
    fixed = {"rig_pose[0].position": E.tolist()}
    fixed.update({f"frustum.mono.{n}": float(v) for n, v in zip(("tan_left", "tan_right", "tan_down", "tan_up"),
                                                                 tans)})
    model = camfit.FitModel(fixed=fixed)
    prob = camfit.make_problem(trial["pts"], [dict(eye="mono", rig_pose=0, point_index=list(range(N_POINTS)),
                                                   pixels=trial["pix"])], (W, H))
    return model, prob.structure


def _tangent_parts(frustum, trials):
    model, st = _model_and_structure(frustum, trials[0])
    layout = build_layout(st, model)
    vals, _ = given_values(layout, st, model)
    free = layout.free_index
    if [layout.names[i] for i in free] != [f"rig_pose[0].rotation.{c}" for c in "xyz"]:
        raise RuntimeError("expected only the orientation to be free")

    def fn(x, args):
        base, q, pts, pix = args
        return residuals(base.at[free].set(x), q, pts, pix, None, None, layout, st, model)

    return fn, layout, jnp.asarray(vals), free


def solve_tangent(frustum, trials, tol, solver):
    """The fitter's own parametrisation and solve loop, started at R_ref = the start."""
    fn, layout, vals, free = _tangent_parts(frustum, trials)
    name = {"lm": "optimistix.levenberg_marquardt", "gn": "optimistix.gauss_newton"}[solver]

    def one(q0, pts, pix):
        th = vals
        q = jnp.stack([q0, jnp.array([1.0, 0, 0, 0])])
        steps, ok = [], False
        for _ in range(2):   # as camfit.fit.fit_arrays: solve in the chart at R_ref, re-centre, solve again
            x, ok, n, _ = solve_least_squares(fn, th[free], (th, q, pts, pix), name, MAX_STEPS, tol)
            th, q = _recentre(th.at[free].set(x), q, layout)
            steps.append(n)
        return q[0], ok, steps[0] + steps[1], steps[0]

    q0 = jnp.stack([camfit.quat_from_matrix(t["R0"]) for t in trials])
    q, ok, steps, first = jax.jit(jax.vmap(one))(q0, jnp.stack([t["pts"] for t in trials]),
                                                 jnp.stack([t["pix"] for t in trials]))
    q = np.asarray(q)
    finite = np.all(np.isfinite(q), 1)
    R = np.array(camfit.quat_to_matrix(np.where(finite[:, None], q, [1.0, 0, 0, 0])))
    R[~finite] = np.nan
    return R, np.asarray(ok) & finite, np.asarray(steps), np.asarray(first)


def solve_fit_batch(frustum, trials):
    model, st = _model_and_structure(frustum, trials[0])
    out = camfit.fit_batch(np.stack([t["pts"] for t in trials]), np.stack([t["pix"] for t in trials]), st, model)
    names = list(out["names"])
    rot = [names.index(f"rig_pose[0].rotation.{c}") for c in "xyz"]
    q = camfit.quat_multiply(out["qref"][:, 0], camfit.geometry.quat_exp(out["theta"][:, rot]))
    return np.asarray(camfit.quat_to_matrix(q)), np.asarray(out["converged"]), np.asarray(out["steps"])


def jacobians_at_truth(frustum, trials):
    """Singular values of J at the truth for both parametrisations, and σ·√((JᵀJ)⁻¹)_yaw,yaw of yaw/pitch/roll."""
    f_ypr = _ypr_residual(frustum)
    fn, layout, vals, free = _tangent_parts(frustum, trials)

    def both(ang, q_true, pts, pix):
        Jy = jax.jacfwd(lambda x: f_ypr(x, (pts, pix)))(ang)
        th = vals
        q = jnp.stack([q_true, jnp.array([1.0, 0, 0, 0])])
        Jt = jax.jacfwd(lambda x: fn(x, (th, q, pts, pix)))(jnp.zeros(3))
        return jnp.linalg.svd(Jy, compute_uv=False), jnp.linalg.svd(Jt, compute_uv=False), Jy

    ang = jnp.asarray([[t["yaw"], np.deg2rad(t["pitch"]), t["roll"]] for t in trials])
    q_true = jnp.stack([camfit.quat_from_matrix(t["R"]) for t in trials])
    sy, st, Jy = jax.jit(jax.vmap(both))(ang, q_true, jnp.stack([t["pts"] for t in trials]),
                                         jnp.stack([t["pix"] for t in trials]))
    sy, st, Jy = np.asarray(sy), np.asarray(st), np.asarray(Jy)
    cond_y = sy[:, 0] / np.maximum(sy[:, -1], 1e-300)
    cond_t = st[:, 0] / np.maximum(st[:, -1], 1e-300)
    sd_yaw = []
    for J in Jy:   # (JᵀJ)⁻¹ = V diag(1/s²) Vᵀ from the SVD of J itself (no squaring of the condition number)
        _, s_, Vt = np.linalg.svd(J, full_matrices=False)
        sd_yaw.append(SIGMA * np.sqrt(np.sum(Vt[:, 0] ** 2 / np.maximum(s_, 1e-300) ** 2)))
    return np.minimum(cond_y, 1e17), cond_t, np.minimum(np.degrees(np.array(sd_yaw)), 180.0)


def _wrap_deg(a):
    return (np.degrees(a) + 180.0) % 360.0 - 180.0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer pitches and trials (about two minutes)")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    if args.quick:
        pitches = [-90.0, -89.9, -85.0, -45.0, 0.0, 45.0, 85.0, 89.9, 90.0]
        n_trials = 12
    else:
        pitches = [-90.0, -89.99, -89.9, -89.0, -85.0, -75.0, -60.0, -30.0, 0.0, 30.0, 60.0, 75.0, 85.0, 89.0,
                   89.9, 89.99, 90.0]
        n_trials = 60
    d = _common.out_dir("exp1_gimbal_lock")
    t0 = time.perf_counter()
    frustum, trials = make_trials(pitches, n_trials)
    tol = default_tol(np.float64)
    R_true = np.stack([t["R"] for t in trials])
    pitch = np.array([t["pitch"] for t in trials])
    methods = {}
    x_ypr = None
    for name, fn in (("ypr LM", lambda: solve_ypr(frustum, trials, tol, "lm")),
                     ("ypr GN", lambda: solve_ypr(frustum, trials, tol, "gn")),
                     ("tangent LM", lambda: solve_tangent(frustum, trials, tol, "lm")),
                     ("tangent GN", lambda: solve_tangent(frustum, trials, tol, "gn")),
                     ("fit_batch", lambda: solve_fit_batch(frustum, trials))):
        _common.progress(f"exp1: {name} on {len(trials)} problems …")
        t1 = time.perf_counter()
        R_est, ok, steps, *extra = fn()
        if name == "ypr LM":
            x_ypr = extra[0]
        err = angle_deg(np.nan_to_num(R_est), R_true)
        err[~np.all(np.isfinite(R_est), axis=(1, 2))] = np.inf
        methods[name] = dict(ok=ok, steps=steps, err=err, success=ok & (err < SUCCESS_DEG),
                             seconds=time.perf_counter() - t1, first=extra[0] if name.startswith("tangent") else None)
    cond_y, cond_t, sd_yaw = jacobians_at_truth(frustum, trials)
    yaw_err = np.abs(_wrap_deg(x_ypr[:, 0] - np.array([t["yaw"] for t in trials])))
    rows = []
    for p in pitches:
        m = pitch == p
        row = {"pitch (deg)": p}
        for name, r in methods.items():
            row[f"{name} ok %"] = 100.0 * r["success"][m].mean()
            row[f"{name} iters"] = float(np.median(r["steps"][m]))
        row["rot. err (deg), ypr LM"] = float(np.median(methods["ypr LM"]["err"][m]))
        row["rot. err (deg), tangent LM"] = float(np.median(methods["tangent LM"]["err"][m]))
        row["cond J ypr"] = float(np.median(cond_y[m]))
        row["cond J tangent"] = float(np.median(cond_t[m]))
        row["yaw err (deg), ypr LM"] = float(np.median(yaw_err[m]))
        row["CRB σ yaw (deg)"] = float(np.median(sd_yaw[m]))
        rows.append(row)
    import matplotlib.pyplot as plt

    x = np.arange(len(pitches))
    fig, axs = plt.subplots(1, 4, figsize=(19, 4.4))
    styles = {"ypr LM": ("tab:red", "o-"), "ypr GN": ("tab:orange", "v:"), "tangent LM": ("tab:blue", "s-"),
              "tangent GN": ("tab:cyan", "D:"), "fit_batch": ("tab:green", "^--")}
    for name, r in methods.items():
        c, st = styles[name]
        axs[0].plot(x, [100 * r["success"][pitch == p].mean() for p in pitches], st, color=c, label=name)
        axs[1].plot(x, [np.median(r["steps"][pitch == p]) for p in pitches], st, color=c, label=name)
    axs[2].semilogy(x, [np.median(cond_y[pitch == p]) for p in pitches], "o-", color="tab:red", label="yaw/pitch/roll")
    axs[2].semilogy(x, [np.median(cond_t[pitch == p]) for p in pitches], "s-", color="tab:blue",
                    label="tangent δ (camfit)")
    axs[3].semilogy(x, [np.median(yaw_err[pitch == p]) for p in pitches], "o-", color="tab:red",
                    label="|yaw error|, ypr LM")
    axs[3].semilogy(x, [np.median(sd_yaw[pitch == p]) for p in pitches], "k--", label="CRB σ of yaw")
    axs[3].semilogy(x, [np.median(methods["tangent LM"]["err"][pitch == p]) for p in pitches], "s-",
                    color="tab:blue", label="rotation error, tangent LM")
    labels = ("converged within 0.1° (%)", "median iterations", "median cond(J) at the truth",
              "median (deg)")
    for ax, yl in zip(axs, labels):
        ax.set_xticks(x)
        ax.set_xticklabels([f"{p:g}" for p in pitches], rotation=60, fontsize=8)
        ax.set_xlabel("true pitch (deg), not to scale")
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Gimbal lock: orientation fits from a {PERTURB_DEG:g}° start, {N_POINTS} points, σ = {SIGMA} px, "
                 f"{n_trials} trials per pitch")
    fig.tight_layout()
    fig.savefig(d / "gimbal_lock.png", dpi=110)
    plt.close(fig)
    fmt = {c: ".3g" for c in rows[0]}
    fmt["pitch (deg)"] = "g"
    lock = np.abs(pitch) >= 89.0
    summary = []
    for n, r in methods.items():
        fin = np.isfinite(r["err"])
        summary.append({
            "method": n, "ok % (all)": 100 * r["success"].mean(),
            "ok % at |pitch| ≥ 89°": 100 * r["success"][lock].mean(),
            "ok % elsewhere": 100 * r["success"][~lock].mean(),
            "solver said converged %": 100 * r["ok"].mean(),
            "median iters": float(np.median(r["steps"])),
            "median iters, 1st solve": None if r["first"] is None else float(np.median(r["first"])),
            "median err (deg)": float(np.median(r["err"][fin])) if fin.any() else None,
            "non-finite results": int((~fin).sum()),
            "wall s (incl. compile)": r["seconds"]})
    text = (f"One eye at a known position with known intrinsics ({W}×{H} px, asymmetric frustum), "
            f"{N_POINTS} points 1–4 m away, pixel noise σ = {SIGMA} px, yaw and roll uniform in ±180°, the start "
            f"the truth turned by {PERTURB_DEG:g}° about a random axis (the same start for the ypr and tangent "
            "methods). optimistix Levenberg–Marquardt (LM) and Gauss–Newton (GN), rtol = atol = "
            f"{tol:g}, at most {MAX_STEPS} steps. The tangent methods run the fitter's own loop: two solves "
            "with a re-centring between (iterations are their sum; the first solve alone is listed too). "
            "`fit_batch` is `camfit.fit_batch` as users call it: no start given, the fitter's linear start, LM. "
            f"ok: the solver reports convergence and the orientation is within {SUCCESS_DEG}° of the truth. "
            "cond J: the condition number of the residuals' Jacobian at the truth (yaw/pitch/roll: with respect to "
            "(α, β, γ); tangent: δ at 0). CRB σ yaw: σ·√((JᵀJ)⁻¹)₀₀ at the truth, the best any unbiased "
            "estimator of the yaw angle can do (at exactly ±90° it is infinite: only α ∓ γ is determined, 3.27; "
            "shown capped at 180°); cond J is capped at 1e17 where J is singular.")
    sections = [("Setup", text), ("Summary", _common.table(summary, fmt={k: ".4g" for k in summary[0]})),
                ("Per pitch (medians over the trials)", _common.table(rows, list(rows[0]), fmt)),
                ("Figure", "![gimbal lock](gimbal_lock.png)")]
    _common.write_markdown(d, "Experiment 1: gimbal lock", _common.header(__file__, argv), sections)
    _common.progress(f"exp1 done in {time.perf_counter() - t0:.0f} s → {d}")


if __name__ == "__main__":
    main()
