"""Experiment 1 — gimbal lock: fitting an eye's orientation near pitch ±90°.

An eye with known position and intrinsics sees N points; its orientation is
fitted from a start 20° away from the truth (the same start for every method)
with Levenberg–Marquardt (optimistix, the same tolerances), in two
parametrisations:

- yaw/pitch/roll (α, β, γ) of (3.19), R = R_y(α) R_x(β) R_z(γ), written here;
- camfit's: R = R_ref · Exp(δ) with δ a tangent increment (the fitter's own
  residuals, solver call and re-centring, `camfit._fit_model.residuals`,
  `camfit._solvers.solve_least_squares`), R_ref the start;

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
from camfit._fit import _recentre, given_values
from camfit._fit_model import build_layout, residuals
from camfit._solvers import default_tol, solve_least_squares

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
            out.append(dict(pitch=p, R=R, R0=R0, pts=pts, pix=pix))
    return frustum, out


def angle_deg(R_est, R_true):
    return np.degrees(np.linalg.norm(np.asarray(camfit.matrix_to_rotvec(np.swapaxes(R_est, -1, -2) @ R_true)),
                                     axis=-1))


def solve_ypr(frustum, trials, tol):
    fr = jnp.asarray(frustum)

    def fn(x, args):
        pts, pix = args
        R = camfit.ypr_to_matrix(x[0], x[1], x[2])
        T = camfit.eye_transform(jnp.asarray(E), R)
        return (camfit.project(pts, T, fr, (W, H)).pixels - pix).reshape(-1)

    def one(x0, pts, pix):
        sol = optx.least_squares(fn, optx.LevenbergMarquardt(rtol=tol, atol=tol), x0, args=(pts, pix),
                                 max_steps=MAX_STEPS, throw=False)
        return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]

    x0 = []
    for t in trials:
        a = camfit.matrix_to_ypr(t["R0"])
        x0.append([float(a.yaw), float(a.pitch), float(a.roll)])
    x, ok, steps = jax.jit(jax.vmap(one))(jnp.asarray(x0), jnp.stack([t["pts"] for t in trials]),
                                          jnp.stack([t["pix"] for t in trials]))
    R_est = np.asarray(camfit.ypr_to_matrix(x[:, 0], x[:, 1], x[:, 2]))
    return R_est, np.asarray(ok), np.asarray(steps)


def _model_and_structure(frustum, trial):
    tans = frustum[:4] / -frustum[4]
    fixed = {"rig_pose[0].position": E.tolist()}
    fixed.update({f"frustum.mono.{n}": float(v) for n, v in zip(("tan_left", "tan_right", "tan_down", "tan_up"),
                                                                 tans)})
    model = camfit.FitModel(fixed=fixed)
    prob = camfit.make_problem(trial["pts"], [dict(eye="mono", rig_pose=0, point_index=list(range(N_POINTS)),
                                                   pixels=trial["pix"])], (W, H))
    return model, prob.structure


def solve_tangent(frustum, trials, tol):
    """The fitter's own parametrisation and solve loop, started at R_ref = the start."""
    model, st = _model_and_structure(frustum, trials[0])
    layout = build_layout(st, model)
    vals, _ = given_values(layout, st, model)
    free = layout.free_index
    if [layout.names[i] for i in free] != [f"rig_pose[0].rotation.{c}" for c in "xyz"]:
        raise RuntimeError("expected only the orientation to be free")

    def fn(x, args):
        base, q, pts, pix = args
        return residuals(base.at[free].set(x), q, pts, pix, None, None, layout, st, model)

    def one(q0, pts, pix):
        th = jnp.asarray(vals)
        q = jnp.stack([q0, jnp.array([1.0, 0, 0, 0])])
        steps, ok = 0, False
        for _ in range(2):   # as camfit.fit_arrays: solve in the chart at R_ref, re-centre, solve again
            x, ok, n, _ = solve_least_squares(fn, th[free], (th, q, pts, pix), "optimistix.levenberg_marquardt",
                                              MAX_STEPS, tol)
            th, q = _recentre(th.at[free].set(x), q, layout)
            steps = steps + n
        return q[0], ok, steps

    q0 = jnp.stack([camfit.quat_from_matrix(t["R0"]) for t in trials])
    q, ok, steps = jax.jit(jax.vmap(one))(q0, jnp.stack([t["pts"] for t in trials]),
                                          jnp.stack([t["pix"] for t in trials]))
    return np.asarray(camfit.quat_to_matrix(q)), np.asarray(ok), np.asarray(steps)


def solve_fit_batch(frustum, trials):
    model, st = _model_and_structure(frustum, trials[0])
    out = camfit.fit_batch(np.stack([t["pts"] for t in trials]), np.stack([t["pix"] for t in trials]), st, model)
    names = list(out["names"])
    rot = [names.index(f"rig_pose[0].rotation.{c}") for c in "xyz"]
    q = camfit.quat_multiply(out["qref"][:, 0], camfit.quat_exp(out["theta"][:, rot]))
    return np.asarray(camfit.quat_to_matrix(q)), np.asarray(out["converged"]), np.asarray(out["steps"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer pitches and trials (about a minute)")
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
    for name, fn in (("yaw/pitch/roll", lambda: solve_ypr(frustum, trials, tol)),
                     ("camfit tangent (same start)", lambda: solve_tangent(frustum, trials, tol)),
                     ("camfit.fit_batch (no start)", lambda: solve_fit_batch(frustum, trials))):
        _common.progress(f"exp1: {name} on {len(trials)} problems …")
        t1 = time.perf_counter()
        R_est, ok, steps = fn()
        err = angle_deg(R_est, R_true)
        methods[name] = dict(ok=ok, steps=steps, err=err, success=ok & (err < SUCCESS_DEG),
                             seconds=time.perf_counter() - t1)
    rows = []
    for p in pitches:
        m = pitch == p
        row = {"pitch (deg)": p}
        for name, r in methods.items():
            short = name.split(" (")[0]
            row[f"{short}: success %"] = 100.0 * r["success"][m].mean()
            row[f"{short}: median iters"] = float(np.median(r["steps"][m]))
            row[f"{short}: median err (deg)"] = float(np.median(r["err"][m]))
            row[f"{short}: max err (deg)"] = float(np.max(r["err"][m]))
        rows.append(row)
    # figures
    import matplotlib.pyplot as plt

    x = np.arange(len(pitches))
    fig, axs = plt.subplots(1, 3, figsize=(15, 4.2))
    styles = {"yaw/pitch/roll": ("tab:red", "o-"), "camfit tangent (same start)": ("tab:blue", "s-"),
              "camfit.fit_batch (no start)": ("tab:green", "^--")}
    for name, r in methods.items():
        c, st = styles[name]
        succ = [100 * r["success"][pitch == p].mean() for p in pitches]
        it = [np.median(r["steps"][pitch == p]) for p in pitches]
        er = [np.median(r["err"][pitch == p]) for p in pitches]
        axs[0].plot(x, succ, st, color=c, label=name)
        axs[1].plot(x, it, st, color=c, label=name)
        axs[2].semilogy(x, er, st, color=c, label=name)
    for ax, yl in zip(axs, ("converged within 0.1° (%)", "median iterations", "median orientation error (deg)")):
        ax.set_xticks(x)
        ax.set_xticklabels([f"{p:g}" for p in pitches], rotation=60, fontsize=8)
        ax.set_xlabel("true pitch (deg), not to scale")
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8)
    fig.suptitle(f"Gimbal lock: orientation fits from a {PERTURB_DEG:g}° start, {N_POINTS} points, σ = {SIGMA} px, "
                 f"{n_trials} trials per pitch")
    fig.tight_layout()
    fig.savefig(d / "gimbal_lock.png", dpi=110)
    plt.close(fig)
    cols = ["pitch (deg)"]
    for name in methods:
        s = name.split(" (")[0]
        cols += [f"{s}: success %", f"{s}: median iters", f"{s}: median err (deg)"]
    fmt = {c: ".3g" for c in cols}
    fmt["pitch (deg)"] = "g"
    summary = [{"method": n, "success %": 100 * r["success"].mean(), "solver said converged %": 100 * r["ok"].mean(),
                "median iters": float(np.median(r["steps"])), "max iters": int(np.max(r["steps"])),
                "median err (deg)": float(np.median(r["err"])), "wall s (incl. compile)": r["seconds"]}
               for n, r in methods.items()]
    lock = np.abs(pitch) >= 89.0
    near = [{"method": n, "success % at |pitch| ≥ 89°": 100 * r["success"][lock].mean(),
             "success % elsewhere": 100 * r["success"][~lock].mean(),
             "median iters at |pitch| ≥ 89°": float(np.median(r["steps"][lock])),
             "median iters elsewhere": float(np.median(r["steps"][~lock]))} for n, r in methods.items()]
    text = (f"Setup: one eye at a known position with known intrinsics ({W}×{H} px, asymmetric frustum), "
            f"{N_POINTS} points 1–4 m away, pixel noise σ = {SIGMA} px, yaw and roll uniform, the start the truth "
            f"turned by {PERTURB_DEG:g}° about a random axis (the same start for the first two methods). "
            f"Levenberg–Marquardt of optimistix with rtol = atol = {tol:g}, at most {MAX_STEPS} steps "
            "(camfit: two solves, the fitter's re-centring; iterations are their sum). "
            f"Success: the solver reports convergence and the orientation is within {SUCCESS_DEG}° of the truth.")
    sections = [("Setup", text), ("Summary", _common.table(summary, fmt={k: ".4g" for k in summary[0]})),
                ("Near the lock", _common.table(near, fmt={k: ".3g" for k in near[0]})),
                ("Per pitch", _common.table(rows, cols, fmt)),
                ("Figure", "![gimbal lock](gimbal_lock.png)")]
    _common.write_markdown(d, "Experiment 1: gimbal lock", _common.header(__file__, argv), sections)
    _common.progress(f"exp1 done in {time.perf_counter() - t0:.0f} s → {d}")


if __name__ == "__main__":
    main()
