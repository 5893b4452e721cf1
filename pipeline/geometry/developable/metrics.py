"""Measurements of a developed mesh."""

from __future__ import annotations

import numpy as np


def developability_metrics(V: np.ndarray, F: np.ndarray) -> dict:
    """DAF = area-weighted fraction of interior vertices with |K| < 1e-3 rad; vertex fractions below
    1e-3 and 1e-2; max and p99 |K| over interior vertices (K = angle defect)."""
    from pipeline.geometry.core.topology import boundary_vertex_mask
    from pipeline.geometry.core.quantities import angle_defect, vertex_areas

    K = np.abs(angle_defect(V, F))
    interior = ~boundary_vertex_mask(F, len(V))
    interior &= np.bincount(F.ravel(), minlength=len(V)) > 0
    A = vertex_areas(V, F, kind="barycentric")
    k, a = K[interior], A[interior]
    if len(k) == 0:
        return {"daf": 1.0, "vertex_fraction_K_1e-3": 1.0, "vertex_fraction_K_1e-2": 1.0, "max_abs_K": 0.0, "p99_abs_K": 0.0}
    return {"daf": float(a[k < 1e-3].sum() / a.sum()), "vertex_fraction_K_1e-3": float(np.mean(k < 1e-3)),
            "vertex_fraction_K_1e-2": float(np.mean(k < 1e-2)), "max_abs_K": float(k.max()),
            "p99_abs_K": float(np.percentile(k, 99))}


def seam_metrics(V: np.ndarray, F: np.ndarray, threshold: float = 1e-3) -> dict:
    """How the curvature is arranged: on seam curves or on isolated cones.

    The *curved* vertices are the interior vertices with |K| ≥ ``threshold`` (the complement of the
    DAF set). Each is classified by how many curved vertices it is joined to by an edge: ≥ 2 (it
    lies on a seam curve, or in a band), 1 (a curve end) or 0 (an isolated cone). Returned:

    * ``curved_vertices``: their number;
    * ``seam_curve_fraction``: fraction of curved vertices with ≥ 2 curved neighbours;
    * ``isolated_fraction``: fraction with none;
    * ``seam_curve_K_fraction`` / ``isolated_K_fraction``: the same, weighted by |K| (a few
      strong cones carry much of the curvature while being few vertices);
    * ``curved_components``: connected pieces of the curved set (edges between curved vertices).
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from pipeline.geometry.core.topology import boundary_vertex_mask, unique_edges
    from pipeline.geometry.core.quantities import angle_defect

    n = len(V)
    K = np.abs(angle_defect(V, F))
    interior = ~boundary_vertex_mask(F, n) & (np.bincount(F.ravel(), minlength=n) > 0)
    hot = interior & (K >= threshold)
    out = {"curved_vertices": int(hot.sum()), "seam_curve_fraction": 1.0, "isolated_fraction": 0.0,
           "seam_curve_K_fraction": 1.0, "isolated_K_fraction": 0.0, "curved_components": 0}
    if not hot.any():
        return out
    E, _ = unique_edges(F)
    E = E[hot[E[:, 0]] & hot[E[:, 1]]]
    nb = np.bincount(E.ravel(), minlength=n)
    h = np.flatnonzero(hot)
    k, c = K[h], nb[h]
    g = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
    labels = connected_components(g, directed=False)[1]
    out.update(seam_curve_fraction=float(np.mean(c >= 2)), isolated_fraction=float(np.mean(c == 0)),
               seam_curve_K_fraction=float(k[c >= 2].sum() / k.sum()),
               isolated_K_fraction=float(k[c == 0].sum() / k.sum()),
               curved_components=int(len(np.unique(labels[h]))))
    return out


def orientation_metrics(V0: np.ndarray, F0: np.ndarray, V: np.ndarray, F: np.ndarray, distance=None,
                        references: np.ndarray | None = None) -> dict:
    """Inverted and folded faces of the result (V, F) against the stage input (V0, F0).

    * ``inverted_faces``: faces whose unit normal turned by more than 90° from the input normal
      they were flowed from (``references``, one per face: the input's vertex normals carried
      through subdivision and remeshing); without references, the nearest-face test below.
    * ``opposed_faces``: faces whose normal points against the normal of the input face closest
      to their centroid (N_f · N_in < 0). Stricter: it also counts faces that are fine but sit
      nearer the *other* side of a part thinner than the flow moved (ear tips), or that passed
      through it.
    * ``folded_edges``: interior edges whose two faces turn by more than 150° (N_f · N_g <
      cos 150°): a fold-over (a sheet doubling back on itself), not a crease a fabricator can bend.
    * ``max_dihedral_turn_deg``: the largest turn between adjacent face normals.
    """
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.core.topology import edge_faces
    from pipeline.geometry.core.quantities import face_normals

    N, N0 = face_normals(V, F), face_normals(V0, F0)
    dist = distance if distance is not None else MeshDistance(V0, F0)
    nearest = dist.query(V[F].mean(axis=1))[2]
    opposed = int(np.count_nonzero(np.einsum("ij,ij->i", N, N0[nearest]) < 0))
    inverted = opposed if references is None else int(np.count_nonzero(np.einsum("ij,ij->i", N, references) < 0))
    ef = edge_faces(F)
    ef = ef[(ef >= 0).all(axis=1)]
    c = np.clip(np.einsum("ij,ij->i", N[ef[:, 0]], N[ef[:, 1]]), -1.0, 1.0)
    return {"inverted_faces": inverted, "opposed_faces": opposed, "folded_edges": int(np.count_nonzero(c < np.cos(np.radians(150.0)))),
            "max_dihedral_turn_deg": float(np.degrees(np.arccos(c.min()))) if len(c) else 0.0}


def energy_totals_one(name: str, V: np.ndarray, F: np.ndarray) -> float:
    """One developability energy summed over vertices."""
    from pipeline.geometry.developable.energies import energy

    return float(energy(name, V, F)[0].sum())


def energy_totals(V: np.ndarray, F: np.ndarray) -> dict:
    """Every developability energy summed over vertices (they can disagree: report all)."""
    from pipeline.geometry.developable.energies import ENERGIES, energy, star_topology

    topo = star_topology(F, len(V))
    return {name: float(energy(name, V, F, topo)[0].sum()) for name in ENERGIES}
