"""What the develop stage measures on a developed mesh: developability (DAF and |K| statistics of
the angle defect (7.1)), where the curvature sits (seam curves or isolated cones), inverted and
folded faces against the input, the developability energies summed (§7.2), and the share of flat
vertices that are hinges (Definition 7.2: flat *and* hinged).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.quantities import angle_defect, face_normals, vertex_areas
from pipeline.geometry.core.topology import boundary_vertex_mask, graph_components
from pipeline.geometry.developable.defect import interior_vertex_mask
from pipeline.geometry.developable.energies import ENERGIES, StarTopology, energy, star_topology
from pipeline.geometry.developable.guard import FOLD_DEG, interior_edge_faces
from pipeline.geometry.developable.hinge import hinge_daf
from pipeline.geometry.developable.seams import induced_edges

__all__ = ["developability_metrics", "seam_metrics", "orientation_metrics", "energy_total", "energy_totals",
           "flat_hinge_fraction", "step_metrics"]


def developability_metrics(V: np.ndarray, F: np.ndarray) -> dict:
    """Over the interior vertices of ``(V, F)``, with K the angle defect (7.1): ``daf`` (developable
    area fraction: the share of barycentric vertex area with |K| < 1e-3 rad),
    ``vertex_fraction_K_1e-3`` / ``vertex_fraction_K_1e-2`` (share of vertices with |K| below
    1e-3 / 1e-2), ``max_abs_K`` and ``p99_abs_K``."""
    K = np.abs(angle_defect(V, F))
    interior = interior_vertex_mask(F, len(V))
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
    n = len(V)
    K = np.abs(angle_defect(V, F))
    hot = interior_vertex_mask(F, n) & (K >= threshold)
    out = {"curved_vertices": int(hot.sum()), "seam_curve_fraction": 1.0, "isolated_fraction": 0.0,
           "seam_curve_K_fraction": 1.0, "isolated_K_fraction": 0.0, "curved_components": 0}
    if not hot.any():
        return out
    E = induced_edges(F, hot)
    nb = np.bincount(E.ravel(), minlength=n)
    h = np.flatnonzero(hot)
    k, c = K[h], nb[h]
    labels = graph_components(n, E)[1]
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

    ``distance``: a :class:`~pipeline.geometry.core.distance.MeshDistance` of the input, if built.
    """
    N, N0 = face_normals(V, F), face_normals(V0, F0)
    dist = distance if distance is not None else MeshDistance(V0, F0)
    nearest = dist.query(V[F].mean(axis=1))[2]
    opposed = int(np.count_nonzero(np.einsum("ij,ij->i", N, N0[nearest]) < 0))
    inverted = opposed if references is None else int(np.count_nonzero(np.einsum("ij,ij->i", N, references) < 0))
    ef = interior_edge_faces(F)
    c = np.clip(np.einsum("ij,ij->i", N[ef[:, 0]], N[ef[:, 1]]), -1.0, 1.0)
    return {"inverted_faces": inverted, "opposed_faces": opposed,
            "folded_edges": int(np.count_nonzero(c < np.cos(np.radians(FOLD_DEG)))),
            "max_dihedral_turn_deg": float(np.degrees(np.arccos(c.min()))) if len(c) else 0.0}


def energy_total(name: str, V: np.ndarray, F: np.ndarray) -> float:
    """One developability energy ``name`` (§7.2) summed over the vertices."""
    return float(energy(name, V, F)[0].sum())


def energy_totals(V: np.ndarray, F: np.ndarray) -> dict:
    """Every developability energy (§7.2) summed over the vertices, by name (they can disagree:
    report all)."""
    topo = star_topology(F, len(V))
    return {name: float(energy(name, V, F, topo)[0].sum()) for name in ENERGIES}


def flat_hinge_fraction(V: np.ndarray, F: np.ndarray, topology: StarTopology | None = None) -> float:
    """Share of the flat interior vertices (|K| < 1e-3) that are hinges too (cov energy (7.4)
    < 1e-3): a vertex with K = 0 need not be a hinge (a slightly crumpled flat star). 1 when no
    vertex is flat."""
    lam = energy("cov", V, F, topology)[0]
    flat = np.abs(angle_defect(V, F)) < 1e-3
    flat &= ~boundary_vertex_mask(F, len(V))
    return float(np.mean(lam[flat] < 1e-3)) if flat.any() else 1.0


def step_metrics(label: str, V: np.ndarray, F: np.ndarray) -> dict:
    """The headline numbers of an intermediate mesh of the flow, prefixed ``label_``: ``daf``,
    ``hinge_daf`` (:func:`~pipeline.geometry.developable.hinge.hinge_daf`), ``vertex_fraction_K_1e-2``
    (:func:`developability_metrics`) and ``seam_curve_fraction`` (:func:`seam_metrics`)."""
    dm = developability_metrics(V, F)
    return {f"{label}_daf": dm["daf"], f"{label}_hinge_daf": hinge_daf(V, F),
            f"{label}_vertex_fraction_K_1e-2": dm["vertex_fraction_K_1e-2"],
            f"{label}_seam_curve_fraction": seam_metrics(V, F)["seam_curve_fraction"]}
