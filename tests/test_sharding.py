"""Batched entry points on two forced host devices (issue 15; docs/scaling.md).

One subprocess (two CPU devices need XLA_FLAGS before JAX starts) runs every
check and prints one JSON record; the tests below read it:

- the one-host example of docs/scaling.md runs as written (it is run first,
  so its own environment lines take effect);
- for ``fit_pose_batch``, ``fit_batch``, the batched ``calibrate_stereo_fast``,
  ``project`` and ``project_fast``: results from inputs split over the two
  devices equal the results from unsplit inputs on one device to 1e-12
  (float64, relative to the largest entry of each field); every output is laid
  out as the input (``NamedSharding`` equality); an uneven batch (999 pose
  problems, 7 fits, 3 rigs on 2 devices) passed with ``devices=`` gives the
  first rows of the unsplit results.

Sizes share compiled programs: the uneven batches are padded to the sizes of
the even ones, and the pose checks reuse the docs' example's own fits.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "scaling.md"
TOL = 1e-12
# The standard deviations are √diag((JᵀJ)⁻¹)·σ: their rounding is the parameters' times cond(JᵀJ) (k3's
# column makes it ~1e4 on the stereo sample), measured 5.8e-12 relative between the split and unsplit
# quick-compiled programs while the parameters agree to 1e-13.
TOL_STDDEV = 1e-10


def _tol(field: str) -> float:
    return TOL_STDDEV if field.startswith("stddev") else TOL


def doc_example() -> str:
    """The one-host example of docs/scaling.md, as written."""
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    return next(b for b in blocks if b.startswith("# scaling_one_host.py"))


def _diff(a, b) -> dict:
    import numpy as np

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    same_nan = bool(np.array_equal(np.isnan(a), np.isnan(b)))
    ok = ~np.isnan(b)
    return {"max_abs_diff": float(np.max(np.abs(a[ok] - b[ok]), initial=0.0)),
            "scale": float(max(1.0, np.max(np.abs(b[ok]), initial=0.0))), "same_nan": same_nan,
            "shape": list(a.shape), "ref_shape": list(b.shape)}


# Not outputs: the names, and the inputs a calibration carries for projection_uncertainty.
NOT_OUTPUTS = ("names", "observations")


def _outputs(out) -> dict:
    items = out._asdict() if hasattr(out, "_asdict") else out
    return {k: v for k, v in items.items() if k not in NOT_OUTPUTS}


def _compare(out, ref, inp) -> dict:
    """Per field of ``out`` (a NamedTuple or dict): the difference to ``ref`` and whether its layout is ``inp``'s."""
    items = _outputs(out)
    refs = ref._asdict() if hasattr(ref, "_asdict") else ref
    return {k: dict(_diff(v, refs[k]), layout_is_input=bool(v.sharding == inp.sharding),
                    n_shards=len(v.addressable_shards)) for k, v in items.items()}


def _uneven(out, ref, n: int) -> dict:
    items = _outputs(out)
    refs = ref._asdict() if hasattr(ref, "_asdict") else ref
    return {k: _diff(v, refs[k][:n]) for k, v in items.items()}


def run_checks() -> dict:
    """Everything, in one process with two host devices (called by the subprocess below).

    The docs' example runs first (its environment lines then take effect) and its arrays are reused: its
    1000 problems split over the devices (``fit``) and its 999 padded to 1000 (``odd``) are compared with
    the unsplit fit of the same 1000. The other programs compile two at a time (two threads), each
    unsplit reference beside its split twin.
    """
    import time
    from concurrent.futures import ThreadPoolExecutor

    rec, t0 = {"seconds": {}}, time.perf_counter()
    doc = {"__name__": "__doc_example__"}
    try:
        exec(compile(doc_example(), str(DOC), "exec"), doc)
        rec["docs_example"] = "ok"
    except Exception as err:  # noqa: BLE001 - reported to the test
        rec["docs_example"] = f"{type(err).__name__}: {err}"
        raise
    rec["seconds"]["docs_example"] = time.perf_counter() - t0

    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import camfit
    from camfit.bench import pose_problems
    from camfit.bench._bench import FRUSTUM, IMAGE_SIZE, stereo_corners_default

    rec["devices"] = len(jax.devices())
    devs = jax.devices()
    points, pixels, K, pts, pix = (doc[k] for k in ("points", "pixels", "K", "pts", "pix"))

    # fit_batch: 8 fits even, 7 uneven (padded to 8), the default solver.
    B, N = 8, 12
    p8, x8, _, _ = pose_problems(B, N, 0.5, seed=2)
    prob = camfit.make_problem(p8[0], [{"eye": "mono", "point_index": list(range(N)), "pixels": x8[0].tolist()}],
                               IMAGE_SIZE)
    tans = np.asarray(FRUSTUM[:4]) / -FRUSTUM[4]
    fixed = {f"frustum.mono.{k}": float(v) for k, v in zip(("tan_left", "tan_right", "tan_down", "tan_up"), tans)}
    model = camfit.FitModel(stereo="mono", fixed=fixed)
    sp8, sx8 = camfit.shard_batch((p8, x8))

    # calibrate_stereo_fast: 4 rigs (noisy copies of OpenCV's sample, 4 views), 3 uneven (padded to 4).
    obj, size, views = camfit.load_stored_corners(stereo_corners_default())
    names = sorted(set(views["left"]) & set(views["right"]))[:4]
    L = np.stack([views["left"][v] for v in names])
    R = np.stack([views["right"][v] for v in names])
    rng = np.random.default_rng(3)
    LB, RB = L + rng.normal(0, 0.2, (4,) + L.shape), R + rng.normal(0, 0.2, (4,) + R.shape)
    sL, sR = camfit.shard_batch((LB, RB))

    def ready(f):
        return lambda: jax.block_until_ready(f())

    jobs = {
        "pose_ref": lambda: camfit.fit_pose_batch(points, pixels, K),
        "stereo_ref": lambda: camfit.calib.calibrate_stereo(obj, LB, RB, size),
        "stereo": lambda: camfit.calib.calibrate_stereo(obj, sL, sR, size),
        "batch_ref": lambda: camfit.fit_batch(p8[:4], x8[:4], prob.structure, model),
        "batch": lambda: camfit.fit_batch(sp8, sx8, prob.structure, model),
    }
    with ThreadPoolExecutor(2) as pool:
        futures = {k: pool.submit(ready(f)) for k, f in jobs.items()}
        res = {k: f.result() for k, f in futures.items()}
    rec["seconds"]["compiled"] = time.perf_counter() - t0

    # fit_pose_batch (the docs' fits against the unsplit one); one target for all problems ((N, 3) points,
    # broadcast on the devices) against the same broadcast unsplit.
    ref = res["pose_ref"]
    pix0 = pixels[0] + np.random.default_rng(4).normal(0, 0.5, pixels.shape)    # scene 0, 1000 noise draws
    shared_ref = camfit.fit_pose_batch(np.broadcast_to(points[0], points.shape), pix0, K)
    pix0_s = camfit.shard_batch(pix0)
    shared = camfit.fit_pose_batch(points[0], pix0_s, K)
    rec["fit_pose_batch"] = {"sharded": _compare(doc["fit"], ref, pix), "uneven": _uneven(doc["odd"], ref, 999),
                             "shared_points": _compare(shared, shared_ref, pix0_s),
                             "converged": float(np.mean(np.asarray(ref.converged)))}

    # project (each fitted eye over its points) and project_fast (one eye, all points).
    T_fit = np.asarray(ref.T_eye_world)
    pref = camfit.project(points, T_fit[:, None], np.asarray(FRUSTUM), IMAGE_SIZE)
    pout = camfit.project(pts, camfit.shard_batch(T_fit[:, None]), np.asarray(FRUSTUM), IMAGE_SIZE)
    flat = points.reshape(-1, 3)
    fref = camfit.project_fast(flat, T_fit[0], np.asarray(FRUSTUM), IMAGE_SIZE)
    flat_s = camfit.shard_batch(flat)
    fout = camfit.project_fast(flat_s, T_fit[0], np.asarray(FRUSTUM), IMAGE_SIZE)
    rec["project"] = {"sharded": _compare(pout, pref, pts)}
    rec["project_fast"] = {"sharded": _compare(fout, fref, flat_s)}

    # fit_batch's reference: each device's half unsplit (the same per-device batch, so the same program
    # but for the layout; a fit's last digits follow the batch size XLA vectorises over, and an iterative
    # solver may then take a step more or less inside its tolerance).
    half = camfit.fit_batch(p8[4:], x8[4:], prob.structure, model)
    bref = {k: np.concatenate([np.asarray(res["batch_ref"][k]), np.asarray(half[k])]) for k in half if k != "names"}
    bodd = camfit.fit_batch(p8[:7], x8[:7], prob.structure, model, devices=devs)
    rec["fit_batch"] = {"sharded": _compare(res["batch"], bref, sx8), "uneven": _uneven(bodd, bref, 7),
                        "converged": float(np.mean(bref["converged"]))}
    sodd = camfit.calib.calibrate_stereo(obj, LB[:3], RB[:3], size, devices=devs)
    rec["calibrate_stereo_fast"] = {"sharded": _compare(res["stereo"], res["stereo_ref"], sL),
                                    "uneven": _uneven(sodd, res["stereo_ref"], 3),
                                    "converged": float(np.mean(np.asarray(res["stereo_ref"].converged)))}
    rec["seconds"]["total"] = time.perf_counter() - t0
    return rec


@pytest.fixture(scope="module")
def record():
    # XLA's quick-compile flags (camfit's CLI uses them: camfit/_compile_cache.py): what is checked is the
    # layout over devices, which they do not touch, and the dozen programs compile in 31 s instead of 67 s.
    from camfit._compile_cache import fast_compile_xla_flags

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2 " + fast_compile_xla_flags(),
               JAX_PLATFORMS="cpu",
               JAX_ENABLE_X64="1",
               # More XLA CPU threads than devices: with 2 devices on 2 cores the batched LAPACK kernels can
               # deadlock (docs/scaling.md, "CPU threads").
               PJRT_NPROC="4")
    proc = subprocess.run([sys.executable, __file__, "--run-checks"], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


ENTRY_POINTS = ("fit_pose_batch", "fit_batch", "calibrate_stereo_fast", "project", "project_fast")


def test_two_devices(record):
    assert record["devices"] == 2


def test_docs_example_runs_as_written(record):
    assert record["docs_example"] == "ok"


@pytest.mark.parametrize("entry", ENTRY_POINTS)
def test_sharded_equals_unsharded(record, entry):
    checks = dict(record[entry])
    checks.pop("uneven", None)
    for name, fields in checks.items():
        if not isinstance(fields, dict):
            continue
        for field, d in fields.items():
            assert d["shape"] == d["ref_shape"], (name, field)
            assert d["same_nan"], (name, field)
            assert d["max_abs_diff"] <= _tol(field) * d["scale"], (name, field, d)


@pytest.mark.parametrize("entry", ENTRY_POINTS)
def test_output_layout_is_the_inputs(record, entry):
    for name, fields in record[entry].items():
        if name == "uneven" or not isinstance(fields, dict):
            continue
        for field, d in fields.items():
            assert d["layout_is_input"] and d["n_shards"] == 2, (name, field, d)


@pytest.mark.parametrize("entry", ("fit_pose_batch", "fit_batch", "calibrate_stereo_fast"))
def test_uneven_batch(record, entry):
    for field, d in record[entry]["uneven"].items():
        assert d["shape"] == d["ref_shape"], field
        assert d["max_abs_diff"] <= _tol(field) * d["scale"], (field, d)


def test_fits_converged(record):
    """The compared fits are real fits (so equality is not that of two failures)."""
    assert record["fit_pose_batch"]["converged"] == 1.0
    assert record["fit_batch"]["converged"] == 1.0
    assert record["calibrate_stereo_fast"]["converged"] == 1.0


if __name__ == "__main__" and sys.argv[1:] == ["--run-checks"]:
    print(json.dumps(run_checks()))
