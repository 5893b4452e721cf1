"""Scan repairs before coarsening: pinholes closed with consistent orientation, large holes and parts
kept, debris dropped, scale- and rigid-motion-invariant."""

import numpy as np
import trimesh

from pipeline.geometry.core.distance import hausdorff_distance
from pipeline.geometry.core.topology import (boundary_loops, doubled_faces, genus, is_consistently_oriented,
                                             nonmanifold_edges)
from pipeline.geometry.remeshing.scan_repair import coarse_edge_length, fill_loops, repair_scan


def sphere_with_holes(subdivisions=4):
    """An icosphere with a one-face pinhole, a two-face pinhole (a 4-loop) and a cap cut off (z > 0.8)."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    c = V[F].mean(axis=1)
    cap = c[:, 2] > 0.8
    f1 = int(np.argmin(np.linalg.norm(c - [1, 0, 0], axis=1)))
    adjacent = np.flatnonzero((np.isin(F, F[f1]).sum(axis=1) == 2))
    f2 = int(np.argmin(np.linalg.norm(c - [-1, 0, 0], axis=1)))
    f3 = int(next(g for g in np.flatnonzero(np.isin(F, F[f2]).sum(axis=1) == 2)))
    keep = ~cap
    keep[[f1, f2, f3]] = False
    assert len(adjacent) == 3
    return V, F[keep]


def debris(offset, size=1e-3):
    """One small triangle ``offset`` away."""
    return np.array([[0, 0, 0], [size, 0, 0], [0, size, 0]], dtype=float) + offset


def test_fill_loops_closes_holes_with_consistent_orientation():
    V, F = sphere_with_holes()
    loops = boundary_loops(F)
    assert [len(L) for L in loops] == [68, 4, 3]
    V2, F2 = fill_loops(V, F, loops)
    assert boundary_loops(F2) == [] and is_consistently_oriented(F2) and len(nonmanifold_edges(F2)) == 0
    assert genus(F2, len(V2)).tolist() == [0] and doubled_faces(F2) == 0
    assert np.array_equal(V2[:len(V)], V) and np.array_equal(F2[:len(F)], F)
    assert len(V2) == len(V) + 2 and len(F2) == len(F) + 68 + 4 + 1
    # closing the pinholes alone moves the surface by less than their size
    V3, F3 = fill_loops(V, F, loops[1:])
    assert boundary_loops(F3)[0].tolist() == loops[0].tolist() and is_consistently_oriented(F3)
    assert hausdorff_distance(V, F, V3, F3) < 0.1


def test_repair_fills_pinholes_keeps_the_large_hole_and_drops_debris():
    V, F = sphere_with_holes()
    n = len(V)
    Vd = np.concatenate([V, debris([3, 0, 0]), debris([0, 3, 0])])
    Fd = np.concatenate([F, [[n, n + 1, n + 2]], [[n + 3, n + 4, n + 5]]])
    V2, F2, rep = repair_scan(Vd, Fd, faces=800, hole_perimeter=2.0, min_part_share=1e-3)
    assert rep["parts_dropped"] == 2 and 0 < rep["part_area_dropped_share"] < 1e-5
    assert rep["holes_filled"] == 2 and 0 < rep["hole_perimeter_max_filled"] < 2.0
    loops = boundary_loops(F2)
    assert len(loops) == 1 and len(loops[0]) > 10           # the cap's hole
    assert len(V2) == len(np.unique(F)) + 1          # the 4-loop's fan centre; debris (and unused) vertices gone
    assert is_consistently_oriented(F2) and np.abs(V2).max() <= 1.0 + 1e-12


def test_repair_is_the_identity_on_a_clean_mesh():
    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    V2, F2, rep = repair_scan(V, F, faces=500, hole_perimeter=2.0, min_part_share=1e-3)
    assert np.array_equal(V2, V) and np.array_equal(F2, F)
    assert rep == {"parts_dropped": 0, "part_area_dropped_share": 0.0, "holes_filled": 0,
                   "hole_perimeter_max_filled": 0.0}


def test_a_lone_triangle_is_never_closed_into_a_doubled_face():
    """With parts kept (min share 0) the boundary of a one-triangle part is a short loop, but closing
    it would put a second face on the same three vertices."""
    V, F = sphere_with_holes()
    n = len(V)
    Vd = np.concatenate([V, debris([3, 0, 0])])
    Fd = np.concatenate([F, [[n, n + 1, n + 2]]])
    V2, F2, rep = repair_scan(Vd, Fd, faces=800, hole_perimeter=2.0, min_part_share=0.0)
    assert rep["parts_dropped"] == 0 and rep["holes_filled"] == 2 and doubled_faces(F2) == 0


def test_repair_is_invariant_under_scaling_and_rigid_motion():
    V, F = sphere_with_holes()
    n = len(V)
    Vd = np.concatenate([V, debris([3, 0, 0])])
    Fd = np.concatenate([F, [[n, n + 1, n + 2]]])
    q, _ = np.linalg.qr(np.random.default_rng(1).standard_normal((3, 3)))
    Vm = 37.0 * Vd @ q.T + [5.0, -2.0, 9.0]
    a = repair_scan(Vd, Fd, faces=800, hole_perimeter=2.0, min_part_share=1e-3)
    b = repair_scan(Vm, Fd, faces=800, hole_perimeter=2.0, min_part_share=1e-3)
    assert np.array_equal(a[1], b[1]) and a[2]["holes_filled"] == b[2]["holes_filled"]
    assert np.allclose(37.0 * a[0] @ q.T + [5.0, -2.0, 9.0], b[0])
    assert np.isclose(coarse_edge_length(Vm, Fd, 100), 37.0 * coarse_edge_length(Vd, Fd, 100))
