"""Regular 4-1 midpoint subdivision (thesis §7.3.2): each triangle splits into four, vertices stay put.

New vertices sit at edge midpoints, so every new vertex is flat (interior of an old face's plane) or a
hinge (on an old edge), and the discrete developability energies of the mesh are unchanged (§7.3.2).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.topology import unique_edges


def midpoint_subdivide(V: np.ndarray, F: np.ndarray, vertex_fields: dict | None = None):
    """One round of 4-1 midpoint subdivision.

    Inputs: V (n,3), F (m,3); optional per-vertex fields (n,...) interpolated linearly to midpoints.
    Outputs: V' (n+ne,3) with the old vertices first and edge midpoints after them in the order of
    ``unique_edges(F)``; F' (4m,3) where face f becomes faces 4f..4f+3 (three corner triangles, then
    the middle one), orientation preserved; and the subdivided fields when given.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    E, face_edge = unique_edges(F)
    mids = n + face_edge  # mids[f, i] is the midpoint of the edge opposite corner i
    V_new = np.vstack([V, 0.5 * (V[E[:, 0]] + V[E[:, 1]])])
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    ma, mb, mc = mids[:, 0], mids[:, 1], mids[:, 2]  # ma opposite a, i.e. on edge bc
    F_new = np.stack([
        np.stack([a, mc, mb], axis=1),
        np.stack([mc, b, ma], axis=1),
        np.stack([mb, ma, c], axis=1),
        np.stack([ma, mb, mc], axis=1),
    ], axis=1).reshape(-1, 3)
    if vertex_fields is None:
        return V_new, F_new
    fields = {k: np.concatenate([np.asarray(x), 0.5 * (np.asarray(x)[E[:, 0]] + np.asarray(x)[E[:, 1]])])
              for k, x in vertex_fields.items()}
    return V_new, F_new, fields
