"""Issue 7, target 1: batched eye-pose fits (known intrinsics, no initial guess) against cv2.solvePnP.

    python benchmarks/bench_pose.py [--batch 1000] [--points 50] [--noise 0.5] [--repeats 5]

Runs ``camfit bench pose`` in this process and writes benchmarks/results/pose.json
(the same record ``camfit bench pose --json`` prints). Timings are comparisons
made in one run: camfit and OpenCV on the same pixels, back to back.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from camfit.bench import bench_pose, summary_lines as _summary_lines

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--points", type=int, default=50)
    ap.add_argument("--noise", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    ap.add_argument("--cache-dir", default=None)
    a = ap.parse_args()
    rec = bench_pose(a.batch, a.points, a.noise, a.repeats, a.seed, a.dtype, a.cache_dir)
    RESULTS.mkdir(exist_ok=True)
    name = "pose.json" if a.dtype == "float64" else f"pose_{a.dtype}.json"
    (RESULTS / name).write_text(json.dumps(rec, indent=1) + "\n")
    print("\n".join(_summary_lines(rec)))
    print(f"wrote {RESULTS / name}")


if __name__ == "__main__":
    main()
