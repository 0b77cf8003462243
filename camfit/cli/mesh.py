"""``camfit mesh FILE [--json] [--inside x,y,z ...]``: the coherence report of an OBJ or PLY mesh.

Prints the counts of ``camfit.mesh_report`` (vertices, triangles, edges,
boundary and non-manifold edges, inconsistently oriented edges, non-manifold
vertices, components, Euler characteristic, genus per component, coherent) as
readable text, or as one JSON object with ``--json``. With ``--inside`` it adds
``inside``: for each point, in the order given, true or false — or null for
all of them when the mesh is not coherent (inside and outside are undefined).
Points may start with a minus sign (``--inside 0,0,0 -1,0,0``); the form
``--inside=-1,0,0`` works too and may be repeated. The exit code is 0
whenever the report was made, incoherent meshes included (scripts read
``coherent``); 2 for bad input.
"""

from __future__ import annotations

import json
import math
import re

import argparse

from ..mesh import inside_mesh, mesh_report, read_mesh
from .main import EXIT_OK, InputError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "mesh",
        help="coherence report of a triangle mesh (OBJ/PLY), and inside/outside tests",
        description="Report a mesh's topology and defects (edges in two triangles, orientation, "
                    "non-manifold edges and vertices, Euler characteristic) and test points inside it.",
        epilog="examples:\n  camfit mesh bunny.obj\n  camfit mesh model.ply --json\n"
               "  camfit mesh torus.obj --inside 0,0,0 1.5,0,0 --json   (true / false / null per point)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE", help="an .obj or .ply file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--inside", metavar="X,Y,Z", nargs="+", action="extend", default=None,
                   help="points to test, in the order the answers are listed")
    # Let "-1,0,0" be read as a point, not as an option (argparse only knows "-1" and "-.5");
    # where this private hook is missing, --inside=-1,0,0 still works.
    if hasattr(p, "_negative_number_matcher"):
        p._negative_number_matcher = re.compile(r"^-\.?\d")
    p.set_defaults(func=run)


def _parse_point(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        xyz = tuple(float(s) for s in parts)
    except ValueError:
        xyz = ()
    if len(xyz) != 3 or not all(math.isfinite(c) for c in xyz):
        raise InputError(f"--inside point {text!r} must be three finite numbers written x,y,z.")
    return xyz  # type: ignore[return-value]


def run(args) -> int:

    points = [_parse_point(s) for s in args.inside] if args.inside is not None else None
    try:
        mesh = read_mesh(args.file)
    except ValueError as err:
        raise InputError(str(err)) from err
    rep = mesh_report(mesh)
    out = {"file": str(args.file), **rep.to_dict()}
    if points is not None:
        res = inside_mesh(mesh, points, report=rep) if points else None
        if res is not None and res.defined:
            out["inside"] = [bool(b) for b in res.inside]
            out["winding"] = [float(w) for w in res.winding]
        else:
            out["inside"] = [None] * len(points)
            if res is not None:
                out["inside_undefined"] = res.reason
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(_text(out, points))
    return EXIT_OK


def _yn(b) -> str:
    return "yes" if b else "no"


def _text(d: dict, points) -> str:
    keys = ("vertices", "triangles", "edges", "boundary_edges", "boundary_loops", "non_manifold_edges",
            "inconsistent_edges", "non_manifold_vertices", "degenerate_triangles", "zero_area_triangles",
            "isolated_vertices", "components", "euler_characteristic")
    lines = [f"mesh {d['file']}"]
    lines += [f"  {k:<24}{d[k]}" for k in keys]
    lines += [f"  {k:<24}{_yn(d[k])}" for k in ("consistently_oriented", "closed", "coherent")]
    if d["volume"] is not None:
        lines.append(f"  {'volume':<24}{d['volume']:.6g}")
    lines.append(f"  {'problems':<24}{'; '.join(d['problems']) if d['problems'] else 'none'}")
    for i, c in enumerate(d["component_reports"]):
        genus = "genus undefined" if c["genus"] is None else f"genus {c['genus']}"
        lines.append(f"  component {i}: {c['vertices']} vertices, {c['triangles']} triangles, "
                     f"{c['edges']} edges, {c['boundary_loops']} boundary loops, "
                     f"euler characteristic {c['euler_characteristic']}, {genus}, "
                     f"{'closed' if c['closed'] else 'open'}")
    if points is not None:
        if "inside_undefined" in d:
            lines.append(f"  inside: undefined ({d['inside_undefined']})")
        for p, b in zip(points, d["inside"]):
            word = "undefined" if b is None else ("inside" if b else "outside")
            lines.append(f"  point ({p[0]:g}, {p[1]:g}, {p[2]:g}): {word}")
    return "\n".join(lines)
