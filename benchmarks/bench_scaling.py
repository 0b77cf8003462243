"""Issue 7, target 4: time per pose problem against the batch size and the points per problem, plotted.

    python benchmarks/bench_scaling.py [--batches 1,10,100,1000,10000] [--points-list 10,100,1000,10000]

camfit's batched fit (one compile per shape, reported apart) and the OpenCV
loops (SOLVEPNP_ITERATIVE, SOLVEPNP_SQPNP) on the same problems. Writes
benchmarks/results/scaling.json and benchmarks/results/scaling.png.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from camfit.bench import bench_scaling, summary_lines as _summary_lines

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--batches", default="1,10,100,1000,10000")
    ap.add_argument("--points-list", default="10,100,1000,10000")
    ap.add_argument("--scaling-points", type=int, default=50)
    ap.add_argument("--scaling-batch", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rec = bench_scaling(tuple(int(x) for x in a.batches.split(",")), tuple(int(x) for x in a.points_list.split(",")), a.scaling_points,
                        a.scaling_batch, a.repeats, a.seed, out_dir=str(RESULTS))
    (RESULTS / "scaling.json").write_text(json.dumps(rec, indent=1) + "\n")
    print("\n".join(_summary_lines(rec)))
    print(f"wrote {RESULTS / 'scaling.json'} and {rec['plot']}")


if __name__ == "__main__":
    main()
