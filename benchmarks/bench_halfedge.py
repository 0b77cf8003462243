"""Benchmark: build the half-edge structure of a ~1,000,000-triangle mesh, and check its adjacency
against trimesh's ``face_adjacency`` on the same mesh (timed in the same run as the reference).

Run from the repository root:

    python benchmarks/bench_halfedge.py                      # torus, 1000 × 500 → 1,000,000 triangles
    python benchmarks/bench_halfedge.py --shape icosphere     # icosphere(8) → 1,310,720 triangles

Prints the times measured (first call in the process, then the best and median of
``--repeats`` calls) and exits non-zero if the adjacency differs from trimesh's.
Not a test: timings depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np


def _timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t, out


def main(argv=None) -> int:
    from camfit.mesh._halfedge import build_halfedges, face_adjacency
    from camfit.mesh._report import mesh_report
    from camfit.mesh._shapes import icosphere, torus

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shape", choices=("torus", "icosphere"), default="torus")
    ap.add_argument("--n-major", type=int, default=1000)
    ap.add_argument("--n-minor", type=int, default=500)
    ap.add_argument("--subdivisions", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)

    t_gen, mesh = _timed(lambda: torus(1.0, 0.3, args.n_major, args.n_minor) if args.shape == "torus"
                         else icosphere(args.subdivisions))
    print(f"mesh: {args.shape}, {mesh.n_vertices} vertices, {mesh.n_triangles} triangles "
          f"(generated in {t_gen:.3f} s)")

    t_first, he = _timed(build_halfedges, mesh.triangles, mesh.n_vertices)
    times = []
    for _ in range(args.repeats):
        t, he = _timed(build_halfedges, mesh.triangles, mesh.n_vertices)
        times.append(t)
    print(f"camfit build_halfedges: first {t_first:.3f} s, best {min(times):.3f} s, "
          f"median {statistics.median(times):.3f} s over {args.repeats} repeats")

    t_adj, ours = _timed(face_adjacency, he)
    print(f"camfit face_adjacency from the structure: {t_adj:.3f} s, {len(ours)} pairs")

    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.triangles, process=False)
    t_ref, ref = _timed(lambda: tm.face_adjacency)
    print(f"trimesh face_adjacency (reference, same mesh, from scratch): {t_ref:.3f} s, {len(ref)} pairs")
    ref = np.sort(np.asarray(ref), axis=1)
    ref = ref[np.lexsort((ref[:, 1], ref[:, 0]))]
    same = ours.shape == ref.shape and bool(np.array_equal(ours, ref))
    print(f"adjacency identical to trimesh: {same}")

    # Each triangle of a closed manifold mesh has exactly three edge neighbours, all through twins.
    neighbours = np.bincount(ours.reshape(-1), minlength=mesh.n_triangles)
    twins_ok = bool(np.all(he.twin >= 0) and np.array_equal(he.twin[he.twin], np.arange(he.n_halfedges)))
    print(f"every triangle has 3 edge neighbours: {bool(np.all(neighbours == 3))}; "
          f"twin(twin(h)) = h: {twins_ok}")

    t_rep, rep = _timed(mesh_report, mesh, he)
    print(f"mesh_report (given the structure): {t_rep:.3f} s; coherent={rep.coherent}, "
          f"euler_characteristic={rep.euler_characteristic}, edges={rep.edges}")
    ok = same and twins_ok and bool(np.all(neighbours == 3)) and rep.coherent
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
