"""``camfit report RESULT.json``: a readable summary of a fit, its errors against a truth, and figures.

Prints the status, the RMS, what the data cannot determine, and every fitted
quantity in working units (IPD and positions in mm, angles in degrees, K in
pixels) with its standard deviation; with ``--truth TRUTH.json`` (as written by
``camfit synth``) also the truth, the error and the error in standard
deviations. Writes REPORT.md and PNG figures (residual vectors over the image
per eye, RMS per image, a histogram of residual lengths) into the output folder.
The figures that place residuals on the image need the PROBLEM.json the fit
read: ``--problem``, or PROBLEM.json beside RESULT.json.

Exit codes: 0 the report was made; 1 the fit had not converged, or an error is
beyond ``--check-z`` standard deviations; 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from . import _json_input as J
from .main import InputError

EPILOG = """examples:
  camfit report run1/RESULT.json                         # summary + figures beside RESULT.json
  camfit report run1/RESULT.json --truth run1/TRUTH.json -o run1/report
  camfit report run1/RESULT.json --truth run1/TRUTH.json --json > report.json
  camfit report run1/RESULT.json --truth run1/TRUTH.json --check-z 5   # exit 1 if an error > 5 sd
"""

_TAN = {"angle_left": "tan_left", "angle_right": "tan_right", "angle_up": "tan_up", "angle_down": "tan_down"}


def register(sub) -> None:
    p = sub.add_parser("report", help="summarise a RESULT.json (errors against a TRUTH.json) with figures",
                       description=__doc__.split("\n\n", 1)[1], epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("result", help="RESULT.json written by camfit fit")
    p.add_argument("--truth", help="TRUTH.json written by camfit synth")
    p.add_argument("--problem", help="the PROBLEM.json the fit read (default: PROBLEM.json beside RESULT.json)")
    p.add_argument("-o", "--output", metavar="DIR", help="folder for REPORT.md and figures (default: beside "
                                                        "RESULT.json)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of text")
    p.add_argument("--no-figures", action="store_true", help="write no PNG figures")
    p.add_argument("--check-z", type=float, metavar="Z",
                   help="exit 1 when some |error| exceeds Z standard deviations (needs --truth)")
    p.set_defaults(func=run)


# ----------------------------------------------------------------------------- building the report

def _row(name, unit, estimate, stddev=None, truth=None, note=""):
    err = None if (estimate is None or truth is None) else estimate - truth
    z = None if (err is None or not stddev) else err / stddev
    return {"quantity": name, "unit": unit, "estimate": estimate, "stddev": stddev, "truth": truth, "error": err,
            "z": z, "note": note}


def _angle_between(q1, q2) -> float:
    """Rotation angle (radians) between unit quaternions q1 and q2 (q ≡ −q)."""
    d = abs(float(np.dot(np.asarray(q1, float), np.asarray(q2, float))))
    d /= np.linalg.norm(q1) * np.linalg.norm(q2)
    return 2.0 * math.acos(min(1.0, d))


def _group(result: dict, eye: str) -> str:
    if eye == "mono":
        return "mono"
    return "shared" if result.get("model", {}).get("frustum", "shared") == "shared" else eye


def _sd(result: dict, name: str):
    v = (result.get("stddev") or {}).get(name)
    return None if v is None else float(v)


def quantities(result: dict, truth: dict | None) -> list[dict]:
    """Rows (quantity, unit, estimate, stddev, truth, error, z) in working units."""
    rows = []
    unident = set(result.get("unidentifiable") or [])
    stereo = result.get("model", {}).get("stereo", "ipd")
    if result.get("ipd") is not None:
        t = truth.get("ipd") if truth else None
        sd = _sd(result, "ipd") if stereo == "ipd" else None
        rows.append(_row("IPD" if stereo == "ipd" else "baseline ‖T‖", "mm", 1e3 * result["ipd"],
                         None if sd is None else 1e3 * sd, None if t is None else 1e3 * t))
    t_poses = truth["rig_poses"] if truth else None
    if truth and len(t_poses) != len(result["rig_poses"]):
        raise InputError(f"TRUTH.json has {len(t_poses)} rig poses but RESULT.json {len(result['rig_poses'])}: "
                         "they are not of the same problem.")
    for k, p in enumerate(result["rig_poses"]):
        for i, c in enumerate("xyz"):
            sd = _sd(result, f"rig_pose[{k}].position.{c}") if stereo != "free" else None
            t = 1e3 * t_poses[k]["position"][i] if truth else None
            rows.append(_row(f"rig_pose[{k}] position {c}", "mm", 1e3 * p["position"][i],
                             None if sd is None else 1e3 * sd, t))
        sds = [_sd(result, f"rig_pose[{k}].rotation.{c}") for c in "xyz"]
        sd = math.degrees(math.sqrt(sum(s * s for s in sds))) if all(s is not None for s in sds) else None
        if truth:
            ang = math.degrees(_angle_between(p["quaternion_wxyz"], t_poses[k]["quaternion_wxyz"]))
            r = _row(f"rig_pose[{k}] orientation error", "deg", None, sd, None,
                     "angle between fitted and true orientation; sd = √(σx²+σy²+σz²)")
            r["error"] = ang
            r["z"] = None if not sd else ang / sd
            rows.append(r)
        else:
            rows.append(_row(f"rig_pose[{k}] orientation", "deg", None, sd, None, "sd = √(σx²+σy²+σz²)"))
    for eye, e in result["eyes"].items():
        te = truth["eyes"].get(eye) if truth else None
        if truth and te is None:
            raise InputError(f"TRUTH.json has no `{eye}` eye but RESULT.json does: they are not of the same problem.")
        g = _group(result, eye)
        for a, tn in _TAN.items():
            tan = math.tan(e["fov"][a])
            sd = _sd(result, f"frustum.{g}.{tn}")
            sd_deg = None if sd is None else math.degrees(sd / (1 + tan * tan))
            rows.append(_row(f"{eye} {a}", "deg", math.degrees(e["fov"][a]), sd_deg,
                             math.degrees(te["fov"][a]) if te else None))
        K = e["opencv"]["K"]
        for lab, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            rows.append(_row(f"{eye} {lab}", "px", float(K[i][j]), None,
                             float(te["opencv"]["K"][i][j]) if te else None))
        for plane, key in (("near", "n"), ("far", "f")):
            name = f"frustum.{g}.{plane}"
            sd = _sd(result, name)
            note = "not identifiable from these data (held)" if name in unident else ""
            r = _row(f"{eye} {plane} plane {key}", "m", float(e["frustum"][key]), sd,
                     float(te["frustum"][key]) if te else None, note)
            if note:
                r["z"] = None
            rows.append(r)
    if truth and result.get("stereo_opencv") and truth.get("stereo_opencv"):
        T = np.asarray(result["stereo_opencv"]["T"], float)
        Tt = np.asarray(truth["stereo_opencv"]["T"], float)
        R = np.asarray(result["stereo_opencv"]["R"], float)
        Rt = np.asarray(truth["stereo_opencv"]["R"], float)
        c = np.clip((np.trace(R @ Rt.T) - 1) / 2, -1.0, 1.0)
        r = _row("stereo R error (right from left)", "deg", None, None, None, "angle of R·R_trueᵀ")
        r["error"] = math.degrees(math.acos(c))
        rows.append(r)
        rows.append(_row("stereo T error ‖T − T_true‖", "mm", None, None, None))
        rows[-1]["error"] = 1e3 * float(np.linalg.norm(T - Tt))
    return rows


def parameter_errors(result: dict, truth: dict) -> list[dict]:
    """Per fitter parameter present in both documents: estimate, truth, error, sd, error/sd."""
    out = []
    unident = set(result.get("unidentifiable") or [])
    for name, tv in (truth.get("parameters") or {}).items():
        if name not in result.get("parameters", {}):
            continue
        ev = float(result["parameters"][name])
        sd = _sd(result, name)
        err = ev - float(tv)
        out.append({"name": name, "estimate": ev, "truth": float(tv), "error": err, "stddev": sd,
                    "z": (err / sd) if sd else None, "identifiable": name not in unident,
                    "fitted": name in (result.get("stddev") or {})})
    return out


def per_image(result: dict, problem: dict | None) -> list[dict] | None:
    if problem is None:
        return None
    res = np.asarray(result["residuals_px"], float).reshape(-1, 2)
    obs = problem["observations"]
    n = [len(o["point_index"]) for o in obs]
    if sum(n) != len(res):
        raise InputError(f"PROBLEM.json has {sum(n)} observations but RESULT.json {len(res)} residuals: "
                         "they are not of the same problem (pass the right --problem).")
    out, s = [], 0
    outl = set(result.get("outliers") or [])
    for i, (o, k) in enumerate(zip(obs, n)):
        r = res[s:s + k]
        out.append({"image": i, "eye": o["eye"], "rig_pose": int(o.get("rig_pose", 0)), "n": k,
                    "rms_px": float(np.sqrt(np.mean(np.sum(r * r, 1)))),
                    "max_px": float(np.max(np.linalg.norm(r, axis=1))),
                    "outliers": int(sum(1 for j in range(s, s + k) if j in outl))})
        s += k
    return out


def build_report(result: dict, truth: dict | None = None, problem: dict | None = None) -> dict:
    """The report as a dict (what ``--json`` prints)."""
    for key in ("status", "rms_px", "rig_poses", "eyes", "residuals_px"):
        J.require(result, key, key)
    st = result["status"]
    sig2 = result.get("sigma2_px2")
    rep = {
        "status": st, "rms_px": result["rms_px"],
        "sigma_px": None if sig2 is None or not np.isfinite(sig2) else float(np.sqrt(sig2)),
        "n_observations": len(result["residuals_px"]), "rank": result.get("rank"), "n_free": result.get("n_free"),
        "unidentifiable": result.get("unidentifiable") or [], "null_combinations": result.get("null_combinations"),
        "outliers": len(result.get("outliers") or []),
        "quantities": quantities(result, truth),
        "per_image": per_image(result, problem),
    }
    if truth is not None:
        rep["parameters"] = parameter_errors(result, truth)
        rep["truth_generator"] = truth.get("generator")
        tob = truth.get("observations")
        if problem is not None and tob and len(tob) == len(problem["observations"]):
            flags = np.concatenate([np.asarray(o.get("outlier", []), bool) for o in tob])
            if len(flags) == len(result["residuals_px"]):
                flagged = set(int(i) for i in np.nonzero(flags)[0])
                found = set(int(i) for i in (result.get("outliers") or []))
                rep["outlier_detection"] = {"true_outliers": len(flagged), "flagged": len(found),
                                            "true_flagged": len(flagged & found)}
    return rep


# ----------------------------------------------------------------------------- text

def _fmt(v, digits=6):
    if v is None:
        return "—"
    if isinstance(v, float) and (abs(v) >= 1e5 or (abs(v) < 1e-3 and v != 0)):
        return f"{v:.4g}"
    return f"{v:.{digits}g}"


def text_report(rep: dict, result_path: str = "") -> str:
    st = rep["status"]
    L = [f"camfit report — {result_path}" if result_path else "camfit report",
         f"status: {'converged' if st.get('converged') else 'NOT converged'} after {st.get('iterations')} iterations "
         f"({st.get('reason')}, {st.get('solver')})",
         f"RMS reprojection error {rep['rms_px']:.4g} px over {rep['n_observations']} observations"
         + (f"; noise estimate σ̂ = {rep['sigma_px']:.4g} px" if rep["sigma_px"] is not None else "")
         + (f"; rank {rep['rank']} of {rep['n_free']} free parameters" if rep["rank"] is not None else "")]
    if rep["unidentifiable"]:
        L.append("not identifiable from these data: " + ", ".join(rep["unidentifiable"]))
    for w in st.get("warnings") or []:
        L.append("warning: " + w)
    if rep["outliers"]:
        L.append(f"outliers flagged by the fit: {rep['outliers']}")
    od = rep.get("outlier_detection")
    if od:
        L.append(f"outliers in the truth: {od['true_outliers']}, of which flagged by the fit: {od['true_flagged']}")
    L.append("")
    has_truth = any(r["truth"] is not None or r["error"] is not None for r in rep["quantities"])
    head = ["quantity", "unit", "estimate", "± sd"] + (["truth", "error", "error/sd"] if has_truth else [])
    table = [head]
    for r in rep["quantities"]:
        row = [r["quantity"], r["unit"], _fmt(r["estimate"]), _fmt(r["stddev"], 3)]
        if has_truth:
            row += [_fmt(r["truth"]), _fmt(r["error"], 3), "—" if r["z"] is None else f"{r['z']:+.2f}"]
        if r["note"]:
            row[-1] += f"  ({r['note']})"
        table.append(row)
    w = [max(len(t[i]) for t in table) for i in range(len(head) - 1)]
    for t in table:
        L.append("  ".join(c.ljust(w[i]) for i, c in enumerate(t[:-1])) + "  " + t[-1])
    if rep["per_image"]:
        L.append("")
        L.append("per image: " + "; ".join(f"#{p['image']} {p['eye']}@{p['rig_pose']} {p['rms_px']:.3g} px"
                                           for p in rep["per_image"][:12])
                 + (" …" if len(rep["per_image"]) > 12 else ""))
    return "\n".join(L)


def markdown_report(rep: dict, result_path: str) -> str:
    L = [f"# camfit report: {result_path}", "", "```", text_report(rep, result_path), "```", ""]
    if rep.get("parameters"):
        L += ["| parameter | estimate | truth | error | sd | error/sd |", "|---|---|---|---|---|---|"]
        for p in rep["parameters"]:
            L.append(f"| {p['name']} | {_fmt(p['estimate'])} | {_fmt(p['truth'])} | {_fmt(p['error'], 3)} | "
                     f"{_fmt(p['stddev'], 3) if p['fitted'] else 'held'} | "
                     f"{'—' if p['z'] is None else format(p['z'], '+.2f')} |")
    if rep.get("figures"):
        L += ["", "Figures:"] + [f"- ![{Path(f).stem}]({Path(f).name})" for f in rep["figures"]]
    return "\n".join(L) + "\n"


# ----------------------------------------------------------------------------- figures

def figures(result: dict, problem: dict | None, rep: dict, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    res = np.asarray(result["residuals_px"], float).reshape(-1, 2)
    norms = np.linalg.norm(res, axis=1)
    outl = np.zeros(len(res), bool)
    outl[np.asarray(result.get("outliers") or [], int)] = True
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.hist(norms, bins=min(50, max(10, len(norms) // 5)), color="0.4")
    ax.set_xlabel("|predicted − observed| (px)")
    ax.set_ylabel("observations")
    ax.set_title(f"residual lengths (RMS {result['rms_px']:.3g} px)")
    fig.tight_layout()
    f = out / "residual_hist.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(str(f))
    if problem is None:
        return files
    W, H = (int(v) for v in problem["image_size"])
    seed_px = problem.get("pixel_convention", "opencv") == "seed"
    obs = problem["observations"]
    px = np.concatenate([np.asarray(o["pixels"], float).reshape(-1, 2) for o in obs])
    if seed_px:
        px = np.stack([px[:, 0], (H - 1) - px[:, 1]], 1)
    eye_of = np.concatenate([[o["eye"]] * len(o["point_index"]) for o in obs])
    inl = norms[~outl]
    typical = float(np.median(inl)) if len(inl) else 1.0
    scale = 0.03 * max(W, H) / max(typical, 1e-12)
    for eye in sorted(set(eye_of.tolist())):
        m = eye_of == eye
        fig, ax = plt.subplots(figsize=(6, 6 * H / W if W >= H else 6 * H / W))
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        ax.set_aspect("equal")
        ok = m & ~outl
        ax.quiver(px[ok, 0], px[ok, 1], res[ok, 0] * scale, res[ok, 1] * scale, angles="xy", scale_units="xy",
                  scale=1, width=0.003, color="tab:blue")
        ax.plot(px[m, 0], px[m, 1], ".", ms=2, color="0.3")
        if np.any(m & outl):
            ax.plot(px[m & outl, 0], px[m & outl, 1], "x", color="tab:red", ms=5, label="flagged outlier")
            ax.legend(loc="lower right", fontsize=8)
        ax.set_title(f"{eye} eye: residuals (predicted − observed) × {scale:.3g}\n"
                     f"arrow of {0.03 * max(W, H):.0f} px = {typical:.3g} px (median)", fontsize=9)
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px, down)")
        fig.tight_layout()
        f = out / f"residuals_{eye}.png"
        fig.savefig(f, dpi=110)
        plt.close(fig)
        files.append(str(f))
    pim = rep["per_image"]
    colors = {"left": "tab:blue", "right": "tab:orange", "mono": "tab:green"}
    fig, ax = plt.subplots(figsize=(max(4.0, 0.35 * len(pim) + 1.5), 3.2))
    ax.bar([p["image"] for p in pim], [p["rms_px"] for p in pim], color=[colors[p["eye"]] for p in pim])
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=c, label=e) for e, c in colors.items() if any(p["eye"] == e for p in pim)],
              fontsize=8)
    ax.set_xticks([p["image"] for p in pim] if len(pim) <= 30 else ax.get_xticks())
    ax.set_xlabel("image (PROBLEM.json order)")
    ax.set_ylabel("RMS (px)")
    ax.set_title("reprojection RMS per image")
    fig.tight_layout()
    f = out / "rms_per_image.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(str(f))
    return files


# ----------------------------------------------------------------------------- command

def run(args) -> int:
    result = J.load_json(args.result, "RESULT")
    truth = J.load_json(args.truth, "TRUTH") if args.truth else None
    if args.check_z is not None and truth is None:
        raise InputError("option `--check-z` needs `--truth`.")
    prob_path = Path(args.problem) if args.problem else Path(args.result).resolve().parent / "PROBLEM.json"
    problem = None
    if args.problem or prob_path.is_file():
        problem = J.load_json(str(prob_path), "PROBLEM")
        J.require(problem, "observations", "observations")
        J.image_size(J.require(problem, "image_size", "image_size"))
    rep = build_report(result, truth, problem)
    out = Path(args.output) if args.output else Path(args.result).resolve().parent
    out.mkdir(parents=True, exist_ok=True)
    rep["figures"] = [] if args.no_figures else figures(result, problem, rep, out)
    (out / "REPORT.md").write_text(markdown_report(rep, args.result))
    rep["files"] = [str(out / "REPORT.md")] + rep["figures"]
    bad_z = []
    if args.check_z is not None:
        bad_z = [r["quantity"] for r in rep["quantities"] if r["z"] is not None and abs(r["z"]) > args.check_z]
        bad_z += [p["name"] for p in rep.get("parameters", []) if p["z"] is not None and abs(p["z"]) > args.check_z]
        rep["check_z"] = {"z": args.check_z, "failed": bad_z}
    if args.json:
        json.dump(rep, sys.stdout, default=float)
        sys.stdout.write("\n")
    else:
        print(text_report(rep, args.result))
        if problem is None:
            print("(no PROBLEM.json found beside RESULT.json: pass --problem for residuals on the image and per image)")
        print("wrote " + ", ".join(rep["files"]))
        if bad_z:
            print(f"check failed: |error| > {args.check_z:g} sd for " + ", ".join(bad_z))
    converged = bool(result["status"].get("converged"))
    return 0 if (converged and not bad_z) else 1
