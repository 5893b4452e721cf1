"""Seams (thesis §7.3.3): the seam vertices of a developed mesh and the cut through them that opens
every component into a topological disk.

Seam vertices (:func:`seam_vertices`) are interior vertices whose per-vertex measure — the
developability energy, or |angle defect| |K| (the intrinsic obstruction to flattening: a vertex with
K = 0 flattens exactly however its star is bent) — exceeds ``ε``, optionally after smoothing the field
with the shared smoothness energies and after excluding the lowest-energy fraction as the authors did.
:func:`cut_developed` joins them by the cut graph
(:func:`pipeline.geometry.parameterization.cutgraph.cut_graph`: a Mehlhorn Steiner tree over the seam
vertices with every boundary loop as one super-terminal, in the ruling-aligned metric
``a·|e| + b·|e|·(1 − (ê·r)²)`` (``r`` the ruling direction of (7.5)), times ``crease_cost`` on the
creases (|dihedral| above ``crease_deg``: cut there, a fold needs no score line), plus the greedy system of ``2g``
loops for each handle; closed genus-0 parts with fewer than two seam vertices get a minimal cut
between two far-apart high-energy vertices), materialises the cut (vertices duplicated along it, faces
in the developed mesh's order) and checks that every component became one disk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import DegenerateMeshError
from pipeline.geometry.core.quantities import angle_defect, dihedral_angles
from pipeline.geometry.core.topology import (boundary_vertex_mask, connected_components, is_consistently_oriented,
                                             nonmanifold_edges, unique_edges)
from pipeline.geometry.parameterization.cutgraph import (CutGraph, crease_weights, cut_graph, cut_mesh, disk_topology,
                                                        edge_weights)

__all__ = ["CutSettings", "DevelopedCut", "seam_vertices", "cut_developed", "cut_metrics"]


@dataclass(frozen=True)
class CutSettings:
    """How the developed mesh is cut (the cut stage's settings of the same names).

    ``measure`` ``"energy"`` or ``"angle_defect"`` (what ``epsilon`` thresholds); ``epsilon`` the
    threshold; ``drop_lowest_fraction`` the quantile of interior values that are never seams (0: off);
    ``smooth`` ``(energy kind, alpha)`` of the smoothing applied to the field first, or None; ``a``, ``b``
    the weights of length and ruling misalignment in the cut metric; ``crease_deg``, ``crease_cost``: an
    edge whose |dihedral| exceeds ``crease_deg`` degrees costs ``crease_cost`` times as much (1: off).
    """

    measure: str
    epsilon: float
    drop_lowest_fraction: float
    smooth: tuple[str, float] | None
    a: float
    b: float
    crease_deg: float = 20.0
    crease_cost: float = 1.0


@dataclass(frozen=True)
class DevelopedCut:
    """The developed mesh ``(V_in, F_in)`` cut into disks.

    ``V`` (n,3) positions of the cut vertices, ``F`` (m,3) the developed faces re-pointed to them (same
    order), ``source`` (n,) int64 developed vertex each cut vertex copies, ``component`` (m,) int64
    connected component 0..k−1 of each face, ``cut_edges`` (c,2) int64 cut edges as developed vertex
    pairs (sorted rows), ``seam`` (n,) uint8 1 at copies of the cut's terminals; ``seams`` (n_in,) bool
    the seam vertices of the developed mesh, ``energy_used`` (n_in,) the field thresholded,
    ``threshold`` the effective threshold; ``graph`` the :class:`~pipeline.geometry.parameterization.cutgraph.CutGraph`;
    ``n_in`` the developed mesh's vertex count, ``length`` the cut's 3-D length Σ|e| and ``diagonal``
    the bounding-box diagonal of the referenced developed vertices.
    """

    V: np.ndarray
    F: np.ndarray
    source: np.ndarray
    component: np.ndarray
    cut_edges: np.ndarray
    seam: np.ndarray
    seams: np.ndarray
    energy_used: np.ndarray
    threshold: float
    graph: CutGraph
    n_in: int
    length: float
    diagonal: float


def seam_vertices(V, F, energy, epsilon: float, drop_lowest_fraction: float = 0.0,
                  smooth: tuple[str, float] | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Seam vertices of ``(V, F)``: the referenced interior vertices whose ``energy`` (n,) exceeds the
    threshold. Returns ``(mask (n,) bool, energy field used (n,), effective threshold)``.

    Boundary vertices are never seams.  With ``smooth = (kind, alpha)`` the field is
    ``smooth(V, F, energy, kind, alpha / h⁴)`` (:func:`pipeline.geometry.operators.smoothing.smooth`,
    ``h`` the mean edge length; over the referenced vertices only); with ``drop_lowest_fraction = q``
    the threshold is ``max(epsilon, quantile_q(interior energies))``.
    """
    V = np.asarray(V, dtype=np.float64)
    n = len(V)
    e = np.asarray(energy, dtype=np.float64).reshape(n)
    if not np.all(np.isfinite(e)):
        raise ValueError("cut: the develop artifact's energy field contains NaN or infinite values")
    if smooth is not None:
        from pipeline.geometry.operators.smoothing import smooth as smooth_field

        kind, alpha = smooth
        E, _ = unique_edges(F)
        h = float(np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1).mean())
        used = np.zeros(n, dtype=bool)
        used[np.asarray(F).ravel()] = True
        if used.all():
            e = smooth_field(V, F, e, kind, alpha / h**4)
        else:  # the operators need every vertex referenced: smooth the referenced ones only
            idx = np.flatnonzero(used)
            remap = np.full(n, -1, dtype=np.int64)
            remap[idx] = np.arange(len(idx))
            e = e.copy()
            e[idx] = smooth_field(V[idx], remap[F], e[idx], kind, alpha / h**4)
    interior = ~boundary_vertex_mask(F, n)
    used = np.zeros(n, dtype=bool)
    used[np.asarray(F).ravel()] = True
    interior &= used
    thr = float(epsilon)
    if drop_lowest_fraction > 0 and interior.any():
        thr = max(thr, float(np.quantile(e[interior], drop_lowest_fraction)))
    return interior & (e > thr), e, thr


def cut_developed(V, F, energy, ruling, settings: CutSettings) -> DevelopedCut:
    """Cut the developed mesh ``(V, F)`` with per-vertex ``energy`` (n,) and ``ruling`` (n,3) (None: no
    ruling alignment) through its seam vertices into one disk per component (see the module docstring).

    The seam measure is ``energy`` or ``|K|`` (``settings.measure``); the cut graph's invented
    terminals prefer high ``(measure, |K|)``. Raises :class:`~pipeline.errors.DegenerateMeshError` for
    a mesh without faces, with non-manifold edges or inconsistent orientation, or when a component does
    not come out a disk.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    if len(F) == 0:
        raise DegenerateMeshError("cut: the developed mesh has no faces; check the develop stage output.")
    if len(nonmanifold_edges(F)):
        raise DegenerateMeshError("cut: the developed mesh has non-manifold edges; it cannot be cut into disks.")
    if not is_consistently_oriented(F):
        raise DegenerateMeshError("cut: the developed mesh is not consistently oriented; re-orient it first.")
    ruling = np.zeros((n, 3)) if ruling is None else np.asarray(ruling, dtype=np.float64).reshape(n, 3)
    K = np.abs(angle_defect(V, F))
    seams, e_used, thr = seam_vertices(V, F, K if settings.measure == "angle_defect" else energy, settings.epsilon,
                                       settings.drop_lowest_fraction, settings.smooth)
    E, fe = unique_edges(F)
    w = crease_weights(edge_weights(V, E, ruling, settings.a, settings.b), dihedral_angles(V, F, (E, fe)),
                       settings.crease_deg, settings.crease_cost)
    cg = cut_graph(V, F, seams, w=w, score=(e_used, K))
    Fc, src = cut_mesh(F, cg.cut, cg.E)
    cut_edges = cg.E[cg.cut]
    ncomp, _, fl = connected_components(Fc, len(src))
    chi, nb = disk_topology(Fc, len(src))
    ncomp_in = connected_components(F, n)[0]
    if ncomp != ncomp_in:
        raise DegenerateMeshError(f"cut: the cut split the mesh into {ncomp} pieces instead of {ncomp_in}")
    bad = np.flatnonzero((chi != 1) | (nb != 1))
    if len(bad):
        c = int(bad[0])
        raise DegenerateMeshError(f"cut: component {c} is not a disk after cutting (Euler characteristic "
                                  f"{int(chi[c])}, {int(nb[c])} boundary loops); the mesh may be non-manifold.")
    seam_cut = cg.terminals[src].astype(np.uint8)
    on_bd = boundary_vertex_mask(Fc, len(src))
    if np.any(seam_cut.astype(bool) & ~on_bd):
        raise DegenerateMeshError("cut: a seam vertex is not on the boundary of the cut mesh (internal error)")
    L = np.linalg.norm(V[cut_edges[:, 1]] - V[cut_edges[:, 0]], axis=1)
    used = np.unique(F)
    diag = float(np.linalg.norm(V[used].max(axis=0) - V[used].min(axis=0)))
    return DevelopedCut(V=V[src], F=Fc, source=src.astype(np.int64), component=fl.astype(np.int64),
                        cut_edges=cut_edges.astype(np.int64), seam=seam_cut, seams=seams, energy_used=e_used,
                        threshold=thr, graph=cg, n_in=n, length=float(L.sum()),
                        diagonal=diag)


def cut_metrics(cut: DevelopedCut) -> dict:
    """The cut stage's metrics: seam_vertices, terminals, extra_terminals, cut_edges,
    cut_length_over_diag (Σ|e| over the cut edges / bounding-box diagonal), components, genus_total,
    loop_edges (cut edges on homotopy loops only), vertices, vertices_in, faces, threshold."""
    cg, ce = cut.graph, cut.cut_edges
    return {
        "seam_vertices": int(cut.seams.sum()),
        "terminals": int(cg.terminals.sum()),
        "extra_terminals": len(cg.extra_terminals),
        "cut_edges": len(ce),
        "cut_length_over_diag": float(cut.length / cut.diagonal) if cut.diagonal > 0 else 0.0,
        "components": int(cut.component.max()) + 1 if len(cut.component) else 0,
        "genus_total": int(cg.genus.sum()),
        "loop_edges": int((cg.loops & ~cg.tree).sum()),
        "vertices": len(cut.source),
        "vertices_in": cut.n_in,
        "faces": len(cut.F),
        "threshold": cut.threshold,
    }
