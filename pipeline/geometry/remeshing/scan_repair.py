"""Scan repairs before coarsening: pinholes filled, debris parts dropped.

A coarse mesh of about m faces has edges of length ``h = sqrt(A / (m √3/4))`` (A the surface area).
A boundary loop whose perimeter is below a couple of h cannot be kept at that size without edges far
shorter than h, which are needles (corners below 1°) that neither the remesher nor the flow's repair can
remove: a scan's pinholes (a few input triangles missing) fill the coarse mesh with them. A connected
part holding a tiny share of the area (loose triangles of a scan) becomes a handful of degenerate coarse
faces. :func:`repair_scan` fills the first and drops the second; the coarsen stage reports both.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.quantities import face_areas
from pipeline.geometry.core.topology import boundary_loops, connected_components
from pipeline.geometry.remeshing.edits import drop_unreferenced

__all__ = ["coarse_edge_length", "loop_perimeters", "fill_loops", "existing_triangles", "part_area_shares", "drop_small_parts",
           "repair_scan"]


def coarse_edge_length(V: np.ndarray, F: np.ndarray, faces: int) -> float:
    """Edge length ``h`` of ``faces`` equilateral triangles covering the area A of ``(V, F)``:
    ``A = faces · (√3/4) h²``."""
    return float(np.sqrt(face_areas(V, F).sum() / (faces * np.sqrt(3.0) / 4.0)))


def loop_perimeters(V: np.ndarray, loops: list[np.ndarray]) -> np.ndarray:
    """``(k,)``: the length of each closed vertex loop ``loops[i]`` (closing edge included)."""
    return np.array([np.linalg.norm(V[L] - V[np.roll(L, -1)], axis=1).sum() for L in loops], dtype=np.float64)


def fill_loops(V: np.ndarray, F: np.ndarray, loops: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Close each boundary loop of ``(V (n,3), F (m,3))``: a loop of three vertices by one triangle,
    a longer one by a fan around a new vertex at the mean of its vertices. The loops must follow the
    boundary half-edges of their faces (:func:`boundary_loops`), so the triangle on loop edge
    (a → b) is (b, a, c): the opposite half-edge, consistent orientation. Returns ``(V', F')``; the
    first n vertices and m faces are the input's."""
    V2, F2 = [np.asarray(V, dtype=np.float64)], [np.asarray(F, dtype=np.int64)]
    n = len(V)
    for L in loops:     # one step per hole (tens), not per face
        L = np.asarray(L, dtype=np.int64)
        nxt = np.roll(L, -1)
        if len(L) == 3:
            F2.append(np.array([[L[1], L[0], L[2]]], dtype=np.int64))
            continue
        V2.append(V[L].mean(axis=0, keepdims=True))
        F2.append(np.stack([nxt, L, np.full(len(L), n)], axis=1))
        n += 1
    return np.concatenate(V2), np.concatenate(F2)


def part_area_shares(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(label (m,), share (k,))``: the connected part of every face and each part's share of the
    total area."""
    _, _, label = connected_components(F, len(V))
    area = np.bincount(label, weights=face_areas(V, F))
    return label, area / max(float(area.sum()), 1e-300)


def drop_small_parts(V: np.ndarray, F: np.ndarray, min_share: float) -> tuple[np.ndarray, np.ndarray, int, float]:
    """Remove the connected parts holding less than ``min_share`` of the area (the largest part is
    always kept) and the vertices no face uses. Returns ``(V', F', parts dropped, area share
    dropped)``."""
    label, share = part_area_shares(V, F)
    drop = share < min_share
    drop[np.argmax(share)] = False
    if not drop.any():
        return V, F, 0, 0.0
    Vk, Fk, _ = drop_unreferenced(V, F[~drop[label]])
    return Vk, Fk, int(drop.sum()), float(share[drop].sum())


def existing_triangles(F: np.ndarray, triples: list[np.ndarray]) -> set[tuple]:
    """The vertex triples of ``triples`` that are faces of ``F`` (any orientation), as sorted tuples.
    Only the faces whose smallest vertex starts one of the triples are compared one by one."""
    if not triples:
        return set()
    Fs = np.sort(F, axis=1)
    wanted = {tuple(sorted(t.tolist())) for t in triples}
    near = Fs[np.isin(Fs[:, 0], [t[0] for t in wanted])]
    return wanted & {tuple(f) for f in near.tolist()}


def repair_scan(V: np.ndarray, F: np.ndarray, faces: int, hole_perimeter: float, min_part_share: float):
    """Drop the parts under ``min_part_share`` of the area (:func:`drop_small_parts`), then fill the
    boundary loops shorter than ``hole_perimeter`` coarse edge lengths (:func:`coarse_edge_length` at
    ``faces`` faces, of the mesh left). A loop of three vertices that already form a face (the whole
    boundary of a one-triangle part) is left open: closing it would double that face.

    Returns ``(V', F', report)``, report: ``parts_dropped``, ``part_area_dropped_share``,
    ``holes_filled``, ``hole_perimeter_max_filled`` (in coarse edge lengths; 0 when none)."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    report = {"parts_dropped": 0, "part_area_dropped_share": 0.0, "holes_filled": 0, "hole_perimeter_max_filled": 0.0}
    if min_part_share > 0:
        V, F, report["parts_dropped"], report["part_area_dropped_share"] = drop_small_parts(V, F, min_part_share)
    if hole_perimeter > 0:
        loops = boundary_loops(F)
        if loops:
            h = coarse_edge_length(V, F, faces)
            per = loop_perimeters(V, loops) / h
            small = [L for L, p in zip(loops, per) if p < hole_perimeter]
            triangles = existing_triangles(F, [L for L in small if len(L) == 3])
            small = [L for L in small if not (len(L) == 3 and tuple(sorted(L.tolist())) in triangles)]
            if small:
                report["holes_filled"] = len(small)
                report["hole_perimeter_max_filled"] = float(per[per < hole_perimeter].max())
                V, F = fill_loops(V, F, small)
    return V, F, report
