"""Topology and quality summary of a triangle mesh: what ``devfab inspect`` prints and what the
coarsen stage records about its result.

Genus per edge-connected component from its Euler characteristic, ``χ = V − E + F = 2 − 2g − b``
with ``b`` its boundary loops (:func:`pipeline.geometry.core.topology.genus`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pipeline.geometry.core import quantities as Q
from pipeline.geometry.core import topology as T

__all__ = ["mesh_report"]


def mesh_report(V, F) -> dict[str, Any]:
    """Summary of a mesh for ``devfab inspect`` (JSON-serialisable plain Python types).

    Keys: ``n_vertices``, ``n_faces``, ``n_edges``, ``n_unreferenced_vertices``, ``components``,
    ``per_component`` (list of dicts: ``vertices``, ``faces``, ``euler_characteristic``,
    ``boundary_loops``, ``genus``, ``closed``), ``closed``, ``boundary_loops`` (number) and
    ``boundary_loop_lengths`` (vertex counts, longest first), ``nonmanifold_edges``,
    ``nonmanifold_vertices``, ``consistently_oriented``, ``surface_area``, ``bbox_min``,
    ``bbox_max``, ``bbox_diagonal``, ``edge_length`` (min/mean/max), ``angles`` (see
    :func:`pipeline.geometry.core.quantities.angle_statistics`) and ``total_abs_angle_defect``.
    """
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = T.as_faces(F)
    n = len(V)
    count, vl, fl = T.connected_components(F, n)
    E, _ = T.unique_edges(F)
    nm_e = T.nonmanifold_edges(F)
    loops = T.boundary_loops(F)
    chi = T.euler_characteristic(F, n)
    nb = T.boundary_loop_count(F, n)
    g = T.genus(F, n)
    nv_c = np.bincount(vl[vl >= 0], minlength=count)
    nf_c = np.bincount(fl, minlength=count)
    used = np.unique(F)
    P = V[used] if len(used) else np.zeros((1, 3))
    L = Q.unique_edge_lengths(V, E)
    oriented = T.is_consistently_oriented(F)
    if len(nm_e) == 0 and oriented:
        nm_v = int(len(T.nonmanifold_vertices(F, n)))
        K = Q.angle_defect(V, F)
        tad = float(np.abs(K).sum())
    else:
        nm_v = None
        tad = None
    return {
        "n_vertices": int(n),
        "n_faces": int(len(F)),
        "n_edges": int(len(E)),
        "n_unreferenced_vertices": int(n - len(used)),
        "components": int(count),
        "per_component": [
            {
                "vertices": int(nv_c[c]),
                "faces": int(nf_c[c]),
                "euler_characteristic": int(chi[c]),
                "boundary_loops": int(nb[c]),
                "genus": int(g[c]),
                "closed": bool(nb[c] == 0),
            }
            for c in range(count)
        ],
        "closed": bool(len(loops) == 0),
        "boundary_loops": int(len(loops)),
        "boundary_loop_lengths": [int(len(lp)) for lp in loops],
        "nonmanifold_edges": int(len(nm_e)),
        "nonmanifold_vertices": nm_v,
        "consistently_oriented": bool(oriented),
        "surface_area": float(Q.face_areas(V, F).sum()),
        "bbox_min": [float(x) for x in P.min(axis=0)],
        "bbox_max": [float(x) for x in P.max(axis=0)],
        "bbox_diagonal": float(np.linalg.norm(P.max(axis=0) - P.min(axis=0))),
        "edge_length": {
            "min": float(L.min()) if len(L) else math.nan,
            "mean": float(L.mean()) if len(L) else math.nan,
            "max": float(L.max()) if len(L) else math.nan,
        },
        "angles": Q.angle_statistics(V, F),
        "total_abs_angle_defect": tad,
    }
