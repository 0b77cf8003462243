"""``bench_compile``: where the first answer's time goes, in fresh processes (``camfit bench compile``).

The README's tour (``_tour.py``: import, a look-at eye and its projection, the first ``camfit.fit`` of 100 points, the
first ``camfit.fit_params`` of both eyes, the first ``jax.grad`` through it, a second ``jax.grad`` of a new
lambda) runs in a child process twice: with an empty persistent cache, then again with the cache the first
left. Each step reports its wall time and, from ``jax_log_compiles``, every program traced, lowered and
compiled in it (seconds each) and the persistent-cache hits; the first run also reports each program's
StableHLO size (``jax_dump_ir_to``). ``camfit fit`` on ``camfit synth stereo-rig --poses 3`` and
``camfit calibrate`` on the shipped 13 pairs' stored corners are timed as commands, empty cache then warm.
The children run with the user's environment less camfit's cache variables and ``XLA_FLAGS`` (XLA's
defaults, as a Python user gets them).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..calib import sample_stereo_9x6
from . import _tour
from ._bench import machine_info
from ._tour import TOUR_STEPS

# The targets of the first-answer issue, in seconds: (step or command, cold, warm).
TARGETS = {"import+fit": (3.0, 1.5), "fit_params": (4.0, 1.5), "grad": (8.0, 1.5), "grad_again": (0.5, 0.5),
           "camfit fit": (3.0, 1.5), "camfit calibrate": (5.0, 3.0)}


def _hlo_sizes(folder: Path) -> list[dict]:
    """The StableHLO modules ``jax_dump_ir_to`` wrote: the largest ten, by program name and size in characters."""
    sizes = []
    for f in folder.glob("*.mlir"):
        m = re.match(r"jax_ir\d+_(?:jit_)?(.+?)(?:\.\d+)?_(?:before|after|compile|original)?", f.name)
        sizes.append({"program": m.group(1) if m else f.stem, "hlo_chars": f.stat().st_size})
    return sorted(sizes, key=lambda d: -d["hlo_chars"])[:10]


def _env(cache: Path, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("CAMFIT_NO_CACHE", "CAMFIT_CACHE_DIR", "XLA_FLAGS",
                                                            "JAX_COMPILATION_CACHE_DIR")}
    return dict(env, CAMFIT_CACHE_DIR=str(cache), JAX_PLATFORMS=env.get("JAX_PLATFORMS", "cpu"), **extra)


def _timed(cmd: list[str], env: dict) -> float:
    t = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if done.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)} exited {done.returncode}: {done.stderr.strip()[-400:]}")
    return round(time.perf_counter() - t, 3)


def bench_compile(cli: bool = True, progress=None) -> dict:
    """The tour in a fresh process, empty cache then warm, and (``cli``) the two commands likewise."""
    say = progress or (lambda msg: None)
    rec = {"kind": "compile", "machine": machine_info()}
    with tempfile.TemporaryDirectory(prefix="camfit-bench-compile-") as tmp:
        tmp = Path(tmp)
        cache, dump = tmp / "cache", tmp / "hlo"
        for run in ("cold", "warm"):
            say(f"tour, {run} cache")
            extra = {"JAX_LOG_COMPILES": "1", **({"JAX_DUMP_IR_TO": str(dump)} if run == "cold" else {})}
            out = tmp / f"tour-{run}.json"
            t = time.perf_counter()
            done = subprocess.run([sys.executable, _tour.__file__, str(out)], env=_env(cache, **extra),
                                  capture_output=True, text=True, timeout=900)
            if done.returncode != 0:
                raise RuntimeError(f"the tour's process exited {done.returncode}: {done.stderr.strip()[-600:]}")
            rec[f"tour_{run}"] = {"process_s": round(time.perf_counter() - t, 3), "steps": json.loads(out.read_text())}
        rec["hlo_largest"] = _hlo_sizes(dump)
        if cli:
            camfit = [sys.executable, "-m", "camfit.cli.main"]
            _timed(camfit + ["--no-cache", "synth", "stereo-rig", "--poses", "3", "-o", str(tmp / "rig")], _env(cache))
            corners = str(sample_stereo_9x6() / "corners_9x6_subpix.npz")
            cmds = {"camfit fit": ["fit", str(tmp / "rig" / "PROBLEM.json"), "-o", str(tmp / "RESULT.json")],
                    "camfit calibrate": ["calibrate", "--corners", corners, "--no-figures", "-o", str(tmp / "cal")]}
            rec["cli"] = {}
            for name, args in cmds.items():
                fresh = tmp / f"cache-{name.split()[1]}"
                say(f"{name}, empty cache then warm")
                rec["cli"][name] = {"cold_s": _timed(camfit + args, _env(fresh)), "warm_s": _timed(camfit + args, _env(fresh))}
    rec["targets"] = _targets(rec)
    return rec


def _targets(rec: dict) -> dict:
    """Each target of the first-answer issue against what was measured: {name: {cold_s, warm_s, target, met}}."""
    out = {}
    for run in ("cold", "warm"):
        s = rec[f"tour_{run}"]["steps"]
        vals = {"import+fit": s["import"]["wall_s"] + s["fit"]["wall_s"], "fit_params": s["fit_params"]["wall_s"],
                "grad": s["grad"]["wall_s"], "grad_again": s["grad_again"]["wall_s"]}
        for k, v in vals.items():
            out.setdefault(k, {})[f"{run}_s"] = round(v, 3)
    for k, v in rec.get("cli", {}).items():
        out[k] = dict(v)
    for k, (cold, warm) in TARGETS.items():
        if k in out:
            out[k]["target_s"] = [cold, warm]
            out[k]["met"] = bool(out[k]["cold_s"] <= cold and out[k]["warm_s"] <= warm)
    return out


def compile_summary_lines(rec: dict) -> list[str]:
    """``bench_compile``'s record, readable."""
    m = rec["machine"]
    lines = [f"first answer in fresh processes ({m['nproc']} cores, load {m['load_average']}, jax {m['jax']})",
             f"{'step':12s} {'empty cache':>12s} {'warm cache':>11s} {'target':>13s}  programs (cold/warm)"]
    for name in TOUR_STEPS:
        c, w = rec["tour_cold"]["steps"][name], rec["tour_warm"]["steps"][name]
        lines.append(f"{name:12s} {c['wall_s']:11.2f}s {w['wall_s']:10.2f}s {'':>13s}  "
                     f"{c['programs_compiled']}/{w['programs_compiled']} compiled, {w['cache_hits']} warm hits")
    lines.append("targets:")
    for k, v in rec["targets"].items():
        t = v.get("target_s")
        lines.append(f"  {k:18s} {v['cold_s']:7.2f}s cold {v['warm_s']:7.2f}s warm"
                     + (f"   ≤ {t[0]:g} / {t[1]:g} s: {'met' if v['met'] else 'NOT met'}" if t else ""))
    lines.append("largest programs (StableHLO characters): " +
                 ", ".join(f"{d['program']} {d['hlo_chars']:,}" for d in rec["hlo_largest"][:5]))
    return lines

