"""A one-line text progress bar for the command line (stderr)."""

from __future__ import annotations

import sys
from pathlib import Path


def progress_bar(i: int, n: int, label: str, stream=None) -> None:
    """A one-line text progress bar (stderr)."""
    stream = stream or sys.stderr
    width = 30
    done = int(width * i / max(n, 1))
    stream.write(f"\r[{'#' * done}{'.' * (width - done)}] {i}/{n} {Path(label).name[:40]:40s}")
    if i == n:
        stream.write("\n")
    stream.flush()
