"""Shared helpers of the experiment scripts: output folder, header line, markdown tables, figures."""

from __future__ import annotations

import datetime
import os
import platform
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"


def out_dir(name: str) -> Path:
    d = RESULTS / name
    d.mkdir(parents=True, exist_ok=True)
    return d


def header(script: str, argv: list[str]) -> str:
    """The line that says which command made a result, and on what."""
    import camfit

    cmd = " ".join(["python", f"experiments/{Path(script).name}"] + list(argv))
    return (f"Made by `{cmd}` on {datetime.date.today().isoformat()} (camfit {camfit.__version__}, "
            f"jax {jax.__version__}, {platform.machine()} CPU, {os.cpu_count()} cores, float64).")


def table(rows: list[dict], columns: list[str] | None = None, fmt: dict | None = None) -> str:
    """A markdown table of dict rows; ``fmt`` maps a column to a format string or a function."""
    if not rows:
        return "(no rows)\n"
    cols = columns or list(rows[0])
    fmt = fmt or {}

    def cell(c, v):
        if v is None:
            return "—"
        f = fmt.get(c)
        if isinstance(v, str):
            return v
        if callable(f):
            return f(v)
        if f:
            return format(v, f)
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(c, r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_markdown(d: Path, title: str, head: str, sections: list[tuple[str, str]]) -> Path:
    text = [f"# {title}", "", head, ""]
    for h, body in sections:
        if h:
            text += [f"## {h}", ""]
        text += [body.rstrip(), ""]
    p = d / "results.md"
    p.write_text("\n".join(text))
    return p


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
