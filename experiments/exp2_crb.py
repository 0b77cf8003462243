"""Experiment 2 — IPD and pose accuracy against pixel noise and the number of points, beside the Cramér–Rao bound.

A headset (the seed's rig: eyes at ∓t/2, one shared asymmetric frustum) sees N
known points; `camfit.fit_batch` fits pose, IPD and frustum tangents with no
initial guess, over many noise draws of the same scene. The empirical RMS
errors are set beside the Cramér–Rao bound σ²(JᵀJ)⁻¹ computed from the
fitter's Jacobian at the truth: the covariance no unbiased estimator can beat.
The ratio CRB²/MSE (the efficiency) is 1 for an estimator that attains the bound.

    python experiments/exp2_crb.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time

import _common
import jax.numpy as jnp
import numpy as np

import camfit
import data_synth
from camfit.fit._fit import given_values
from camfit.fit._model import build_layout
from camfit.fit._result import jacobian

SEED = 7


def scene(n_max):
    """One headset and a pool of n_max points in view of both eyes (noise-free), from data_synth."""
    for seed in range(SEED, SEED + 50):
        ds = data_synth.generate("stereo-rig", seed, n_points=n_max, pixel_sigma=0.0, frustum="shared",
                                 depth_range=(0.7, 4.0))
        if len(ds.pixels) == 2 * n_max:    # every point seen by both eyes
            return ds, seed
    raise RuntimeError("no seed gave a scene with every point in view of both eyes")


def subproblem(ds, n):
    obs = []
    for ob in ds.problem["observations"]:
        obs.append(dict(eye=ob["eye"], rig_pose=0, point_index=ob["point_index"][:n], pixels=ob["pixels"][:n]))
    return camfit.make_problem(ds.points[:n], obs, ds.image_size)


def truth_theta(ds, layout, st, model):
    vals, _ = given_values(layout, st, model)
    th = np.array(vals)
    for k, c in enumerate("xyz"):
        th[layout.index(f"rig_pose[0].position.{c}")] = ds.rig_positions[0][k]
    th[layout.index("ipd")] = ds.ipd
    for name, v in ds.truth["parameters"].items():
        if name.startswith("frustum.shared.tan"):
            th[layout.index(name)] = v
    qref = np.stack([ds.rig_quaternions[0], [1.0, 0, 0, 0]])
    return th, qref


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="two point counts, three noise levels, 40 trials")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    if args.quick:
        Ns, sigmas, T = [12, 48], [0.3, 1.0, 3.0], 40
    else:
        Ns, sigmas, T = [8, 16, 32, 64, 128], [0.1, 0.3, 1.0, 3.0], 200
    d = _common.out_dir("exp2_crb")
    t0 = time.perf_counter()
    ds, seed = scene(max(Ns))
    model = camfit.FitModel(stereo="ipd", frustum="shared")
    rng = np.random.default_rng(1)
    rows = []
    for n in Ns:
        prob = subproblem(ds, n)
        st = prob.structure
        layout = build_layout(st, model)
        free = layout.free_index
        th_true, q_true = truth_theta(ds, layout, st, model)
        # the bound: J of the noise-free residuals at the truth (the fitter's own Jacobian)
        J, r0, *_ = jacobian(jnp.asarray(th_true), jnp.asarray(q_true), prob, layout, model, free)
        if np.max(np.abs(r0)) > 1e-8:
            raise RuntimeError(f"the truth does not reproduce the noise-free pixels ({np.max(np.abs(r0))} px)")
        cov1 = np.linalg.inv(J.T @ J)
        names = [layout.names[i] for i in free]
        i_ipd = names.index("ipd")
        i_pos = [names.index(f"rig_pose[0].position.{c}") for c in "xyz"]
        i_rot = [names.index(f"rig_pose[0].rotation.{c}") for c in "xyz"]
        crb1 = dict(ipd=1e3 * np.sqrt(cov1[i_ipd, i_ipd]), pos=1e3 * np.sqrt(np.trace(cov1[np.ix_(i_pos, i_pos)])),
                    rot=np.degrees(np.sqrt(np.trace(cov1[np.ix_(i_rot, i_rot)]))))
        B = len(sigmas) * T
        sig = np.repeat(sigmas, T)
        pix = prob.pixels[None] + rng.normal(size=(B,) + prob.pixels.shape) * sig[:, None, None]
        _common.progress(f"exp2: N = {n}: {B} fits …")
        t1 = time.perf_counter()
        out = camfit.fit_batch(np.broadcast_to(prob.points, (B,) + prob.points.shape), pix, st, model)
        dt = time.perf_counter() - t1
        theta, qref = np.asarray(out["theta"]), np.asarray(out["qref"])
        ok = np.asarray(out["converged"])
        e_ipd = 1e3 * (theta[:, layout.index("ipd")] - ds.ipd)
        e_pos = 1e3 * np.linalg.norm(theta[:, [layout.index(f"rig_pose[0].position.{c}") for c in "xyz"]]
                                     - ds.rig_positions[0], axis=1)
        rot = [layout.index(f"rig_pose[0].rotation.{c}") for c in "xyz"]
        q = np.asarray(camfit.quat_multiply(qref[:, 0], camfit.geometry.quat_exp(theta[:, rot])))
        R = np.asarray(camfit.quat_to_matrix(q))
        R_true = np.asarray(camfit.quat_to_matrix(ds.rig_quaternions[0]))
        e_rot = np.degrees(np.linalg.norm(np.asarray(camfit.matrix_to_rotvec(np.swapaxes(R, -1, -2) @ R_true)),
                                          axis=1))
        for s in sigmas:
            m = sig == s
            gross = (np.abs(e_ipd) > 20 * s * crb1["ipd"]) | (e_pos > 20 * s * crb1["pos"])
            good = m & ok & ~gross
            rmse = dict(ipd=np.sqrt(np.mean(e_ipd[good] ** 2)), pos=np.sqrt(np.mean(e_pos[good] ** 2)),
                        rot=np.sqrt(np.mean(e_rot[good] ** 2)))
            row = {"N points": n, "σ (px)": s, "fits": int(m.sum()), "failed": int((m & ~(ok & ~gross)).sum()),
                   "IPD RMSE (mm)": rmse["ipd"], "IPD CRB (mm)": s * crb1["ipd"],
                   "IPD bias (mm)": float(np.mean(e_ipd[good])),
                   "IPD eff.": (s * crb1["ipd"]) ** 2 / rmse["ipd"] ** 2,
                   "pos RMSE (mm)": rmse["pos"], "pos CRB (mm)": s * crb1["pos"],
                   "pos eff.": (s * crb1["pos"]) ** 2 / rmse["pos"] ** 2,
                   "rot RMSE (deg)": rmse["rot"], "rot CRB (deg)": s * crb1["rot"],
                   "rot eff.": (s * crb1["rot"]) ** 2 / rmse["rot"] ** 2,
                   "ms per fit (batched, incl. compile)": 1e3 * dt / B}
            rows.append(row)
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(16, 4.5))
    cmap = plt.get_cmap("viridis")
    for j, n in enumerate(Ns):
        rr = [r for r in rows if r["N points"] == n]
        c = cmap(j / max(1, len(Ns) - 1))
        s = [r["σ (px)"] for r in rr]
        axs[0].loglog(s, [r["IPD RMSE (mm)"] for r in rr], "o", color=c, label=f"N = {n}: fit")
        axs[0].loglog(s, [r["IPD CRB (mm)"] for r in rr], "--", color=c, label=f"N = {n}: CRB")
        for k, (key, mk) in enumerate((("IPD eff.", "o-"), ("pos eff.", "s:"), ("rot eff.", "^--"))):
            axs[1].semilogx(s, [r[key] for r in rr], mk, color=c, label=f"N = {n}, {key.split()[0]}" if j == 0 or
                            k == 0 else None)
    for key, mk, lab in (("IPD", "o-", "IPD (mm)"), ("pos", "s-", "position (mm)"), ("rot", "^-", "rotation (deg)")):
        s_ref = 1.0 if 1.0 in sigmas else sigmas[len(sigmas) // 2]
        rr = [r for r in rows if r["σ (px)"] == s_ref]
        unit = "deg" if key == "rot" else "mm"
        axs[2].loglog([r["N points"] for r in rr], [r[f"{key} RMSE ({unit})"] for r in rr], mk, label=f"{lab}: fit")
        axs[2].loglog([r["N points"] for r in rr], [r[f"{key} CRB ({unit})"] for r in rr], "k:", lw=1)
    axs[0].set_xlabel("pixel noise σ (px)")
    axs[0].set_ylabel("IPD RMS error (mm)")
    axs[0].set_title("IPD error vs noise (dots: fit, dashes: CRB)")
    axs[0].legend(fontsize=7, ncol=2)
    axs[1].axhline(1.0, color="k", lw=0.8)
    axs[1].set_xlabel("pixel noise σ (px)")
    axs[1].set_ylabel("efficiency CRB² / MSE")
    axs[1].set_title("how close the fit comes to the bound")
    axs[1].set_ylim(0, 1.3)
    axs[1].legend(fontsize=7)
    axs[2].set_xlabel("number of points N")
    axs[2].set_ylabel("RMS error")
    axs[2].set_title(f"error vs N at σ = {s_ref:g} px (dotted: CRB)")
    axs[2].legend(fontsize=7)
    for ax in axs:
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(d / "crb.png", dpi=110)
    plt.close(fig)
    fmt = {k: ".3g" for k in rows[0]}
    fmt.update({"N points": "d", "fits": "d", "failed": "d"})
    text = (f"Scene: data_synth `stereo-rig` seed {seed} (IPD {1e3 * ds.ipd:.2f} mm, "
            f"{ds.image_size[0]}×{ds.image_size[1]} px per eye, one shared asymmetric frustum, points 0.7–4 m away, "
            "all in view of both eyes); the N-point problems use the first N points of one pool. "
            "Model: stereo `ipd`, frustum `shared` — 11 free parameters (position 3, rotation 3, IPD, four frustum "
            f"tangents). {T} noise draws per (N, σ), fitted by `camfit.fit_batch` (optimistix LM, no initial guess). "
            "CRB: σ²(JᵀJ)⁻¹ with J the fitter's Jacobian (`camfit.fit._result.jacobian`) at the truth; position "
            "and rotation use the trace over their three components (the RMS length of the error vector). "
            "Efficiency = CRB²/MSE. 'failed': not converged, or an IPD or position error above 20 × the CRB "
            "(excluded from the RMSE). With n draws an efficiency has a sampling error of about ±√(2/n) "
            f"(±{np.sqrt(2 / T):.2f} here).")
    _common.write_markdown(d, "Experiment 2: IPD and pose accuracy vs the Cramér–Rao bound",
                           _common.header(__file__, argv),
                           [("Setup", text), ("Results", _common.table(rows, list(rows[0]), fmt)),
                            ("Figure", "![CRB](crb.png)")])
    _common.progress(f"exp2 done in {time.perf_counter() - t0:.0f} s → {d}")


if __name__ == "__main__":
    main()
