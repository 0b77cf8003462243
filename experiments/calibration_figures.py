"""The calibration figures of `camfit calibrate` on OpenCV's stereo sample (13 pairs, 9 × 6 corners, 25 mm).

Runs the command itself on the shipped JPEGs (corners detected, then the joint stereo fit, calibration.yml/.json,
the per-view table and every figure) into experiments/results/calibration_sample/, and the left camera alone
into experiments/results/calibration_sample/mono/.

    python experiments/calibration_figures.py
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from camfit.calib import sample_stereo_9x6  # noqa: E402
from camfit.cli.main import main  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "calibration_sample"


def run() -> int:
    d = sample_stereo_9x6()
    rc = main(["calibrate", "--left", str(d / "left*.jpg"), "--right", str(d / "right*.jpg"), "--board", "9x6",
               "--square", "0.025", "-o", str(OUT)])
    rc_mono = main(["calibrate", "--left", str(d / "left*.jpg"), "--board", "9x6", "--square", "0.025",
                    "-o", str(OUT / "mono")])
    return max(rc, rc_mono)


if __name__ == "__main__":
    sys.exit(run())
