"""The report of a fit (what ``camfit report`` prints and writes): every fitted quantity in working units with its
standard deviation, errors against a TRUTH.json, per-image RMS; text and markdown renderings.

Works on the RESULT.json / TRUTH.json / PROBLEM.json dicts (docs/formats.md), so a saved result needs no refit.
"""

from __future__ import annotations

import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .. import _json_fields as J
from ..geometry._quaternion import quat_to_matrix
from ..geometry._rotvec import rotation_angle

_TAN = {"angle_left": "tan_left", "angle_right": "tan_right", "angle_up": "tan_up", "angle_down": "tan_down"}


def _row(name, unit, estimate, stddev=None, truth=None, note=""):
    err = None if (estimate is None or truth is None) else estimate - truth
    z = None if (err is None or not stddev) else err / stddev
    return {"quantity": name, "unit": unit, "estimate": estimate, "stddev": stddev, "truth": truth, "error": err,
            "z": z, "note": note}


def _angle_between(q1, q2) -> float:
    """Rotation angle (radians) between quaternions q1 and q2 (q ≡ −q)."""
    R1, R2 = (np.asarray(quat_to_matrix(jnp.asarray(q, jnp.float64)), np.float64) for q in (q1, q2))
    return float(rotation_angle(R1, R2))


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
    stereo = result.get("model", {}).get("stereo", "ipd")
    if result.get("ipd") is not None:
        t = truth.get("ipd") if truth else None
        sd = _sd(result, "ipd") if stereo == "ipd" else None
        rows.append(_row("IPD" if stereo == "ipd" else "baseline ‖T‖", "mm", 1e3 * result["ipd"],
                         None if sd is None else 1e3 * sd, None if t is None else 1e3 * t))
    t_poses = truth["rig_poses"] if truth else None
    if truth and len(t_poses) != len(result["rig_poses"]):
        raise ValueError(f"TRUTH.json has {len(t_poses)} rig poses but RESULT.json {len(result['rig_poses'])}: "
                         "they are not of the same problem.")
    for k, p in enumerate(result["rig_poses"]):
        rows += _pose_rows(result, k, p, t_poses[k] if truth else None, stereo)
    for eye, e in result["eyes"].items():
        te = truth["eyes"].get(eye) if truth else None
        if truth and te is None:
            raise ValueError(f"TRUTH.json has no `{eye}` eye but RESULT.json does: they are not of the same problem.")
        rows += _eye_rows(result, eye, e, te)
    if truth and result.get("stereo_opencv") and truth.get("stereo_opencv"):
        rows += _stereo_error_rows(result["stereo_opencv"], truth["stereo_opencv"])
    return rows


def _pose_rows(result: dict, k: int, p: dict, tp: dict | None, stereo: str) -> list[dict]:
    """Rig pose ``k``'s rows: its position in mm and its orientation (its error against ``tp``, the truth's)."""
    rows = []
    for i, c in enumerate("xyz"):
        sd = _sd(result, f"rig_pose[{k}].position.{c}") if stereo != "free" else None
        t = 1e3 * tp["position"][i] if tp else None
        rows.append(_row(f"rig_pose[{k}] position {c}", "mm", 1e3 * p["position"][i],
                         None if sd is None else 1e3 * sd, t))
    sds = [_sd(result, f"rig_pose[{k}].rotation.{c}") for c in "xyz"]
    sd = math.degrees(math.sqrt(sum(s * s for s in sds))) if all(s is not None for s in sds) else None
    if not tp:
        return rows + [_row(f"rig_pose[{k}] orientation", "deg", None, sd, None, "sd = √(σx²+σy²+σz²)")]
    ang = math.degrees(_angle_between(p["quaternion_wxyz"], tp["quaternion_wxyz"]))
    r = _row(f"rig_pose[{k}] orientation error", "deg", None, sd, None,
             "angle between fitted and true orientation; sd = √(σx²+σy²+σz²)")
    r["error"] = ang
    r["z"] = None if not sd else ang / sd
    return rows + [r]


def _eye_rows(result: dict, eye: str, e: dict, te: dict | None) -> list[dict]:
    """The eye's rows: its four frustum angles, OpenCV's fx, fy, cx, cy, its near and far planes and its
    distortion coefficients (or wide lens' terms) that are fitted or held away from 0."""
    rows = []
    unident = set(result.get("unidentifiable") or [])
    g = _group(result, eye)
    wide = "lens" in e["opencv"]
    for a, tn in _TAN.items():
        tan = math.tan(e["fov"][a])
        sd = _sd(result, f"frustum.{g}.{tn}")
        sd_deg = None if sd is None else math.degrees(sd / (1 + tan * tan))
        rows.append(_row(f"{eye} {a}", "deg", math.degrees(e["fov"][a]), sd_deg,
                         math.degrees(te["fov"][a]) if te else None,
                         "the tangents' angle (K's), not the lens' field of view" if wide else ""))
    K = e["opencv"]["K"]
    for lab, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
        rows.append(_row(f"{eye} {lab}", "px", float(K[i][j]), None,
                         float(te["opencv"]["K"][i][j]) if te else None))
    for plane, key in (("near", "n"), ("far", "f")):
        name = f"frustum.{g}.{plane}"
        note = "not identifiable from these data (held)" if name in unident else ""
        r = _row(f"{eye} {plane} plane {key}", "m", float(e["frustum"][key]), _sd(result, name),
                 float(te["frustum"][key]) if te else None, note)
        if note:
            r["z"] = None
        rows.append(r)
    return rows + _distortion_rows(result, eye)


def _distortion_rows(result: dict, eye: str) -> list[dict]:
    """The eye's distortion coefficients (``distortion.<eye>.*``) that are fitted or held away from 0."""
    prefix, sd = f"distortion.{eye}.", result.get("stddev") or {}
    return [_row(f"{eye} {name[len(prefix):]}", "", float(v), _sd(result, name), None)
            for name, v in (result.get("parameters") or {}).items()
            if name.startswith(prefix) and (name in sd or v != 0)]


def _stereo_error_rows(fitted: dict, true: dict) -> list[dict]:
    """The stereo relation's errors: the angle of R·R_trueᵀ and ‖T − T_true‖ of OpenCV's R, T."""
    R, Rt = np.asarray(fitted["R"], float), np.asarray(true["R"], float)
    T, Tt = np.asarray(fitted["T"], float), np.asarray(true["T"], float)
    r = _row("stereo R error (right from left)", "deg", None, None, None, "angle of R·R_trueᵀ")
    r["error"] = math.degrees(float(rotation_angle(R, Rt)))
    t = _row("stereo T error ‖T − T_true‖", "mm", None, None, None)
    t["error"] = 1e3 * float(np.linalg.norm(T - Tt))
    return [r, t]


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
        raise ValueError(f"PROBLEM.json has {sum(n)} observations but RESULT.json {len(res)} residuals: "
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
