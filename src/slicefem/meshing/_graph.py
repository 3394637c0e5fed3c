"""Connected components of integer graphs: a numba union-find, shared by the
reconstruction (components of tets and of vertex stars) and its verification (P5/P6/P8)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["components", "roots"]


def components(n_nodes: int, a: NDArray[np.int64], b: NDArray[np.int64], shift: int = 0
               ) -> NDArray[np.int64]:
    """Connected-component label of each node of the graph with links ``a[i]–b[i]`` (node
    ids ``a >> shift``: ``shift=2`` links the tets of face slots ``4 t + f``), numbered
    0, 1, … in the order of each component's smallest node (as scipy's
    ``connected_components``); int32 while the nodes fit."""
    like = np.empty(0, np.int32 if n_nodes < 2**31 else np.int64)
    return _components_nb(int(n_nodes), np.ascontiguousarray(a), np.ascontiguousarray(b),
                          int(shift), like, np.empty(0, np.bool_))


def roots(labels: NDArray[np.integer]) -> NDArray[np.bool_]:
    """Whether each node is the smallest node of its component (labels numbered as
    :func:`components` numbers them)."""
    if len(labels) == 0:
        return np.zeros(0, bool)
    seen = np.maximum.accumulate(labels)
    return np.r_[True, labels[1:] > seen[:-1]]


@numba.njit(cache=True, nogil=True)
def _components_nb(n, a, b, shift, like, keep):  # noqa: ANN001, ANN202
    """Connected components (union-find) of ``n`` nodes linked by ``a[i] >> shift`` –
    ``b[i] >> shift`` (both ends in ``keep`` unless it is empty), numbered 0, 1, … in
    the order of their smallest node (as scipy's ``connected_components``); one array of
    ``like``'s dtype, labelled in place."""
    parent = np.empty(n, like.dtype)
    for i in range(n):
        parent[i] = i
    every = len(keep) == 0
    for i in range(len(a)):
        x, y = a[i] >> shift, b[i] >> shift
        if not every and not (keep[x] and keep[y]):
            continue
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x < y:
            parent[y] = x
        elif y < x:
            parent[x] = y
    # roots are the smallest members (parent[i] <= i): in increasing order, each node's
    # parent already points at its root
    for i in range(n):
        parent[i] = parent[parent[i]]
    # then the label of each root, in increasing order, in place: a node's entry still
    # holds its root (smaller, so already relabelled) when its turn comes
    k = 0
    for i in range(n):
        r = parent[i]
        if r == i:
            parent[i] = k
            k += 1
        else:
            parent[i] = parent[r]
    return parent
