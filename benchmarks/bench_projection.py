"""Issue 7, target 3: one million points through the whole chain with the flags, against cv2.projectPoints.

    python benchmarks/bench_projection.py [--points 1000000] [--repeats 5] [--dtype float64]

Times ``camfit.project`` (jitted; pixels, seed pixels, NDC, depth, in_front,
in_frustum) and the fused ``project_fast`` (pixels, in_front, in_frustum)
against ``cv2.projectPoints`` (pixels only) on the same points, and writes
benchmarks/results/projection.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from camfit.bench import bench_project, summary_lines as _summary_lines

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    a = ap.parse_args()
    rec = bench_project(a.points, a.repeats, a.seed, a.dtype)
    RESULTS.mkdir(exist_ok=True)
    name = "projection.json" if a.dtype == "float64" else f"projection_{a.dtype}.json"
    (RESULTS / name).write_text(json.dumps(rec, indent=1) + "\n")
    print("\n".join(_summary_lines(rec)))
    print(f"wrote {RESULTS / name}")


if __name__ == "__main__":
    main()
