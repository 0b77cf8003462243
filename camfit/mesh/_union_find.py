"""Connected components by vectorised union-find (used by welding and by the half-edge components)."""

from __future__ import annotations

import numpy as np
from jaxtyping import Int

IntArr = Int[np.ndarray, "n"]


def union_find_labels(n: int, pairs: Int[np.ndarray, "k 2"]) -> IntArr:
    """Connected components of ``n`` nodes joined by ``pairs``; a node's label is its component's lowest node.

    Vectorised hook-and-compress: roots are hooked onto the smaller root of
    each pair, then paths are halved by pointer jumping, until no pair joins
    two roots.
    """
    parent = np.arange(n, dtype=np.int64)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    a, b = pairs[:, 0], pairs[:, 1]
    while a.size:
        ra, rb = parent[a], parent[b]
        diff = ra != rb
        if not diff.any():
            break
        lo = np.minimum(ra[diff], rb[diff])
        hi = np.maximum(ra[diff], rb[diff])
        np.minimum.at(parent, hi, lo)
        while True:
            pp = parent[parent]
            if np.array_equal(pp, parent):
                break
            parent = pp
        keep = diff  # pairs already inside one component stay so
        a, b = a[keep], b[keep]
    return parent
