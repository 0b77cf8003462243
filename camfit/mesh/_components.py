"""Connected components of an undirected graph (used by welding, the half-edge components and the report)."""

from __future__ import annotations

import numpy as np
from jaxtyping import Int

IntArr = Int[np.ndarray, "n"]


def component_labels(n: int, pairs: Int[np.ndarray, "k 2"]) -> IntArr:
    """Connected components of ``n`` nodes joined by ``pairs``; a node's label is its component's lowest node
    (scipy's ``connected_components`` numbers them; the first node of each number is its lowest)."""
    # scipy.sparse on first use: most programs that import camfit never label a graph, and its import is long.
    import scipy.sparse
    import scipy.sparse.csgraph

    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    graph = scipy.sparse.coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, number = scipy.sparse.csgraph.connected_components(graph, directed=False)
    lowest = np.unique(number, return_index=True)[1]
    return lowest[number].astype(np.int64)
