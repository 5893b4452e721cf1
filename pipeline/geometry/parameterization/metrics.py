"""What a flattened cut net is measured by: area distortion, isometric stretch, overlap, glued-length
mismatch, the angle defect away from seams, the turning of each piece's boundary (:func:`flatten_metrics`);
and the folds of the net, interior edges that bend (:func:`fold_edges`)."""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.quantities import angle_defect, dihedral_angles, face_areas
from pipeline.geometry.parameterization.flatstate import CutState
from pipeline.geometry.parameterization.overlap import face_stretch, glue_mismatch, piece_overlap, signed_uv_areas

__all__ = ["away_from_seams", "outline_turning", "flatten_metrics", "fold_edges"]


def away_from_seams(V, F, lay, seam, E) -> tuple[np.ndarray, np.ndarray]:
    """``(boundary (n,) bool, away (n,) bool)``: the cut-boundary vertices of the layout ``lay`` and the
    interior vertices that are neither seam vertices (``seam`` (n,) bool) nor 1-ring neighbours of one
    (over the unique edges ``E``)."""
    bmask = np.zeros(len(V), dtype=bool)
    bmask[lay.bedges[:, 0]] = True
    near = seam.copy()
    near[E[seam[E[:, 0]], 1]] = True
    near[E[seam[E[:, 1]], 0]] = True
    return bmask, ~bmask & ~near


def outline_turning(uv, lay, source) -> tuple[np.ndarray, np.ndarray]:
    """Turning angle of each piece's outline at each of its vertices, in the plane: ``(|turn| (nb,)
    degrees, junction (nb,) bool)`` over the boundary rows of ``lay`` (row r: the turn at
    ``bedges[r, 0]`` between the incoming and the outgoing edge, 0 on a straight run, 180 at a slit
    tip). ``junction`` marks the vertices where three or more pieces' corners meet (``source`` (n,) has
    three or more copies of them): corners the outline must have."""
    P = lay.n_pieces
    be = lay.bedges
    nxt = np.arange(len(be)) + 1
    prv = np.arange(len(be)) - 1
    ends = lay.offsets[1:P + 1] - 1
    starts = lay.offsets[:P]
    nxt[ends] = starts
    prv[starts] = ends
    a, b, c = uv[be[prv, 0]], uv[be[:, 0]], uv[be[nxt, 0]]
    d1, d2 = b - a, c - b
    turn = np.degrees(np.abs(np.arctan2(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0], np.einsum("ij,ij->i", d1, d2))))
    copies = np.bincount(source, minlength=int(source.max()) + 1 if len(source) else 0)
    return turn, copies[source[be[:, 0]]] >= 3


def flatten_metrics(state: CutState, counts: dict, uv, seam, E, scale: float, overlap_tolerance: float,
                    stretch_limit: float | None) -> tuple[dict, np.ndarray]:
    """The flatten stage's metrics of the net ``state`` with plane positions ``uv`` (model units ×
    ``scale``), and the per-face log area ratio ``log(|A_uv| / (scale² A_3d))`` (m,).

    ``counts`` the refinement counts (:data:`pipeline.geometry.parameterization.refine.COUNTS`),
    ``seam`` (n,) bool seam vertices, ``E`` the unique edges of ``state.F``. Metrics: pieces,
    smallest_piece_faces, flipped_triangles (signed UV area ≤ 0), overlap_area_fraction (area covered
    twice over the 3-D area), area_distortion_mean/max (|log area ratio|), stretch_p95/max
    (max(σ1, 1/σ2)), seam_mismatch_max (relative length mismatch over glued pairs), abs_K_p99 (|angle
    defect| away from seams, :func:`away_from_seams`), turning_error_max (|Σk̃ − 2π| over the pieces),
    outline_turn_mean_deg / outline_turn_over_30_share (mean |turn| of the outlines per vertex and the
    share turning more than 30°, junctions of three or more pieces excepted, :func:`outline_turning`),
    the counts (resolution_edits, shattered_faces, pieces_joined among them), turning_clamped, stretch_over_limit_pieces (pieces whose largest stretch exceeds
    ``stretch_limit``), unresolved_pieces (pieces overlapping by more than ``overlap_tolerance`` of
    their area or with flipped triangles), faces_flattened, faces, vertices.
    """
    lay, V, F = state.layout, state.V, state.F
    P = lay.n_pieces
    A3 = face_areas(V, F) * scale ** 2
    Auv = signed_uv_areas(uv, F)
    logr = np.log(np.maximum(np.abs(Auv), 1e-300) / A3)
    stretch = face_stretch(V * scale, F, uv)
    worst = np.zeros(P)
    np.maximum.at(worst, lay.piece, stretch)
    overlap, stuck = 0.0, 0
    for p in range(P):
        ov = piece_overlap(uv, F[lay.piece == p], lay.loops[p])
        overlap += ov["overlap_area"]
        stuck += (ov["overlap_area"] > overlap_tolerance * ov["area"]) or len(ov["flipped"]) > 0
    mism = glue_mismatch(uv, lay)
    turn, junction = outline_turning(uv, lay, state.src)
    plain = turn[~junction]
    bmask, away = away_from_seams(V, F, lay, seam, E)
    K = angle_defect(V, F, boundary_mask=bmask)
    sizes = np.bincount(lay.piece, minlength=P)
    turning = np.array([state.k_target[L].sum() for L in lay.loops])
    return {
        "pieces": P, "smallest_piece_faces": int(sizes.min()) if P else 0,
        "flipped_triangles": int((Auv <= 0).sum()),
        "overlap_area_fraction": overlap / max(float(A3.sum()), 1e-300),
        "area_distortion_mean": float(np.abs(logr).mean()), "area_distortion_max": float(np.abs(logr).max()),
        "stretch_p95": float(np.percentile(stretch, 95)), "stretch_max": float(stretch.max()),
        "seam_mismatch_max": float(mism.max()) if len(mism) else 0.0,
        "outline_turn_mean_deg": float(plain.mean()) if len(plain) else 0.0,
        "outline_turn_over_30_share": float((plain > 30.0).mean()) if len(plain) else 0.0,
        "abs_K_p99": float(np.percentile(np.abs(K[away]), 99)) if away.any() else 0.0,
        "turning_error_max": float(np.abs(turning - 2 * np.pi).max()) if P else 0.0,
        "splits": counts["splits"], "cones_cut": counts["cones"], "tips_extended": counts["tips"],
        "strict_rounds": counts["strict"], "turning_clamped": int(state.clamped.sum()),
        "cracks_glued": counts["cracks"], "pieces_merged": counts["merged"], "stretch_cuts": counts["stretch"],
        "resolution_edits": counts["resolved"], "shattered_faces": counts["shattered"],
        "pieces_joined": counts["joined"], "outline_fans_moved": counts.get("faired", 0),
        "seam_vertex_moves": counts.get("relaxed", 0),
        "stretch_over_limit_pieces": int((worst > stretch_limit).sum()) if stretch_limit else 0,
        "unresolved_pieces": int(stuck), "faces_flattened": state.solved_faces,
        "faces": len(F), "vertices": len(V),
    }, logr


def fold_edges(V, F, E, fe, tolerance_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Interior edges (two faces) whose signed dihedral angle θ (mountain > 0, from the 3-D positions)
    has |θ| > ``tolerance_deg``: ``(mask over E (ne,) bool, θ (ne,) rad)``; ``(E, fe)`` from
    :func:`pipeline.geometry.core.topology.unique_edges`."""
    theta = dihedral_angles(V, F, (E, fe))
    cnt = np.bincount(fe.ravel(), minlength=len(E))
    return (cnt == 2) & (np.abs(theta) > np.deg2rad(tolerance_deg)), theta
