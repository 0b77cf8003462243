"""Issue 7, target 2: whole stereo calibration against cv2.stereoCalibrate, on OpenCV's own sample corners.

    python benchmarks/bench_stereo.py [--repeats 20] [--batch 100] [--corners PATH]

Times ``camfit.calib.calibrate_stereo`` and ``cv2.stereoCalibrate`` one after the
other in this process on the same corners — from scratch (flags 0), intrinsics
free from cv2.calibrateCamera's guess (CALIB_USE_INTRINSIC_GUESS), intrinsics
fixed (CALIB_FIX_INTRINSIC) — and, with ``--batch``, B noisy copies of the rig
in one camfit call against a loop of stereoCalibrate. Writes
benchmarks/results/stereo.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from camfit.bench import bench_stereo, summary_lines as _summary_lines

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--noise", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--corners", default=None)
    a = ap.parse_args()
    rec = bench_stereo(a.corners, a.repeats, None, a.batch, a.noise, a.seed)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "stereo.json").write_text(json.dumps(rec, indent=1) + "\n")
    print("\n".join(_summary_lines(rec)))
    print(f"wrote {RESULTS / 'stereo.json'}")


if __name__ == "__main__":
    main()
