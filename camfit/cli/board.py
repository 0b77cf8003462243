"""``camfit board SPEC -o board.png|.svg|.pdf [--dpi N] [--margin M]``: a printable calibration target at true
scale (``camfit.calib.write_target``). SPEC is a board spec (``camfit.calib.parse_target``): chessboard, charuco,
aprilgrid or circles. Exit code 0 when written, 2 for a spec that does not parse or a file that cannot be written.
"""

from __future__ import annotations

import argparse

from ..calib import parse_target, write_target
from .main import EXIT_OK, output_errors


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "board",
        help="write a printable calibration target (chessboard, ChArUco, AprilGrid, circles) at true scale",
        description="Write a calibration target to print at true scale: PNG at --dpi, or vector PDF/SVG.",
        epilog="examples:\n  camfit board chessboard:9x6:0.025 -o board.pdf\n"
               "  camfit board charuco:5x7:0.04:0.03:DICT_5X5_100 -o charuco.png --dpi 300\n"
               "  camfit board aprilgrid:6x6:0.088:0.3 -o aprilgrid.svg\n"
               "  camfit board circles:4x11:0.02:asymmetric -o circles.png",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("spec", metavar="SPEC", help="the board spec, e.g. charuco:5x7:0.04:0.03:DICT_5X5_100")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="board.png, board.pdf or board.svg")
    p.add_argument("--dpi", type=float, default=300.0, help="dots per inch of the PNG (default 300)")
    p.add_argument("--margin", type=float, default=0.01, help="white paper around the board, metres (default 0.01)")
    p.set_defaults(func=run)


def run(args) -> int:
    target = parse_target(args.spec)
    with output_errors(args.output):
        w, h = write_target(target, args.output, dpi=args.dpi, margin=args.margin)
    width, height = (s + 2 * args.margin for s in target.shapes().size)
    print(f"wrote {args.output}: {target.spec}, {width * 1000:.1f} × {height * 1000:.1f} mm "
          f"({w} × {h} px at {args.dpi:g} dpi); print at 100 % scale")
    return EXIT_OK
