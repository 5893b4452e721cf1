"""Coarsening core: acceptance on the Stanford bunny, determinism, topology invariants."""

import math

import numpy as np
import pytest
import trimesh

from tests.meshdata import welded_mesh
from pipeline.geometry.core.distance import MeshDistance, hausdorff_distance
from pipeline.geometry.core.topology import (
    boundary_loops,
    genus,
    is_consistently_oriented,
    nonmanifold_edges,
    nonmanifold_vertices,
)
from pipeline.geometry.core.quantities import corner_angles
from pipeline.geometry.remeshing.coarsen import coarsen_mesh
from pipeline.geometry.remeshing.decimation import decimate_by_collapse, decimate_quadric
from pipeline.geometry.remeshing.isotropic import edge_length_for_face_count, isotropic_remesh
from pipeline.geometry.remeshing.slivers import clean_slivers


def _check_manifold(V, F):
    assert len(nonmanifold_edges(F)) == 0
    assert len(nonmanifold_vertices(F, len(V))) == 0
    assert is_consistently_oriented(F)
    assert len(np.unique(F)) == len(V), "no unreferenced vertices"


def _annulus(n_theta=64, n_r=8, wave=0.15):
    r = np.linspace(1.0, 2.0, n_r + 1)
    t = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    R, Tt = np.meshgrid(r, t, indexing="ij")
    V = np.stack([R * np.cos(Tt), R * np.sin(Tt), wave * np.sin(3 * Tt) * (R - 1)], -1).reshape(-1, 3)
    idx = np.arange(len(V)).reshape(n_r + 1, n_theta)
    a = idx[:-1, :]
    b = np.roll(idx[:-1, :], -1, axis=1)
    c = np.roll(idx[1:, :], -1, axis=1)
    d = idx[1:, :]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F


@pytest.fixture(scope="module")
def bunny(meshes):
    return welded_mesh(meshes / "bunny.obj")


@pytest.fixture(scope="module")
def bunny_coarse(bunny):
    V, F = bunny
    return coarsen_mesh(V, F, target_faces=3000)


def test_bunny_acceptance(bunny, bunny_coarse):
    V, F = bunny
    Vc, Fc, info = bunny_coarse
    assert len(boundary_loops(F)) == 5 and int(genus(F, len(V))[0]) == 0
    assert abs(len(Fc) - 3000) <= 300
    _check_manifold(Vc, Fc)
    assert len(boundary_loops(Fc)) == 5
    assert genus(Fc, len(Vc)).tolist() == [0]
    th = np.degrees(corner_angles(Vc, Fc))
    assert th.min() >= 20.0
    assert np.mean((th >= 30) & (th <= 90)) >= 0.95
    diag = np.linalg.norm(V.max(0) - V.min(0))
    assert hausdorff_distance(V, F, Vc, Fc) <= 0.01 * diag
    # outward orientation kept: the enclosed signed volume (holes are small) stays positive
    vol = np.einsum("ij,ij->i", Vc[Fc[:, 0]], np.cross(Vc[Fc[:, 1]], Vc[Fc[:, 2]])).sum() / 6
    vol0 = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    assert vol * vol0 > 0 and abs(vol / vol0 - 1) < 0.05
    assert info["faces"] == len(Fc) and info["boundary_loops"] == 5


def test_decimate_quadric_keeps_bunny_holes(bunny):
    V, F = bunny
    Vd, Fd, method = decimate_quadric(V, F, 3000, return_method=True)
    _check_manifold(Vd, Fd)
    assert len(boundary_loops(Fd)) == 5
    assert genus(Fd, len(Vd)).tolist() == [0]
    assert 2500 <= len(Fd) <= 7500  # the guarded decimation may stop above the target
    assert method.startswith("quadric")
    # a mesh the library handles without damage is returned as the library made it
    Vs, Fs = decimate_quadric(V, F, 10000)
    _check_manifold(Vs, Fs)
    assert len(boundary_loops(Fs)) == 5 and abs(len(Fs) - 10000) <= 100


def test_coarsen_is_deterministic(meshes):
    V, F = welded_mesh(meshes / "spot.obj")
    a = coarsen_mesh(V, F, target_faces=800)
    b = coarsen_mesh(V.copy(), F.copy(), target_faces=800)
    assert a[0].tobytes() == b[0].tobytes()
    assert a[1].tobytes() == b[1].tobytes()
    assert abs(len(a[1]) - 800) <= 80


def test_mesh_below_target_is_unchanged(meshes):
    V, F = welded_mesh(meshes / "spot.obj")
    Vc, Fc, info = coarsen_mesh(V, F, target_faces=len(F) + 100)
    np.testing.assert_array_equal(Vc, V)
    np.testing.assert_array_equal(Fc, F)
    assert info["method"] == "clean_only"


def test_sphere_remesh_stays_on_sphere():
    ref = trimesh.creation.icosphere(subdivisions=4)
    start = trimesh.creation.icosphere(subdivisions=2)
    V0, F0 = np.asarray(ref.vertices), np.asarray(ref.faces, dtype=np.int64)
    L = 0.12
    Vr, Fr = isotropic_remesh(np.asarray(start.vertices), np.asarray(start.faces, dtype=np.int64), L,
                              iterations=6, reference=(V0, F0))
    _check_manifold(Vr, Fr)
    assert genus(Fr, len(Vr)).tolist() == [0] and len(boundary_loops(Fr)) == 0
    # on the reference polyhedron, hence within its chordal gap of the unit sphere
    r = np.linalg.norm(Vr, axis=1)
    assert np.all(r <= 1 + 1e-9) and np.all(r >= 1 - 2e-3)
    assert MeshDistance(V0, F0).query(Vr)[1].max() < 1e-9
    # isotropic: edges near L, face count near 4A/(sqrt(3) L^2)
    E = np.unique(np.sort(np.concatenate([Fr[:, [0, 1]], Fr[:, [1, 2]], Fr[:, [2, 0]]]), axis=1), axis=0)
    el = np.linalg.norm(Vr[E[:, 0]] - Vr[E[:, 1]], axis=1)
    # splits/collapses keep edges within [4/5, 4/3] L; the final relaxation may stretch a few a bit
    assert 0.8 * L < np.median(el) < 1.2 * L and el.max() <= 1.5 * L
    expect = 4 * ref.area / (math.sqrt(3) * L ** 2)
    assert 0.75 * expect < len(Fr) < 1.25 * expect
    assert np.degrees(corner_angles(Vr, Fr)).min() > 15


def test_mountain_keeps_its_boundary(meshes):
    V, F = welded_mesh(meshes / "mountain.obj")
    Vc, Fc, _ = coarsen_mesh(V, F, target_faces=1500)
    _check_manifold(Vc, Fc)
    assert len(boundary_loops(Fc)) == len(boundary_loops(F)) == 1
    assert genus(Fc, len(Vc)).tolist() == genus(F, len(V)).tolist()
    assert abs(len(Fc) - 1500) <= 150


def test_annulus_keeps_two_boundary_loops():
    V, F = _annulus()
    assert len(boundary_loops(F)) == 2
    # coarsen
    Vc, Fc, _ = coarsen_mesh(V, F, target_faces=300)
    _check_manifold(Vc, Fc)
    assert len(boundary_loops(Fc)) == 2 and genus(Fc, len(Vc)).tolist() == [0]
    # refine: boundary vertices stay on the input boundary polylines (inner r=1, outer r=2)
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
    Vr, Fr = isotropic_remesh(V, F, edge_length_for_face_count(area, 3000), iterations=4)
    _check_manifold(Vr, Fr)
    loops = boundary_loops(Fr)
    assert len(loops) == 2
    gap = 2.0 * (1 - math.cos(math.pi / 64)) + 1e-9  # chordal gap of the outer input polygon
    for lp in loops:
        rad = np.linalg.norm(Vr[lp, :2], axis=1)
        target = 1.0 if rad.mean() < 1.5 else 2.0
        assert np.all(np.abs(rad - target) <= gap)


def test_torus_keeps_genus():
    t = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=96, minor_sections=48)
    V, F = np.asarray(t.vertices), np.asarray(t.faces, dtype=np.int64)
    Vc, Fc, _ = coarsen_mesh(V, F, target_faces=1000)
    _check_manifold(Vc, Fc)
    assert genus(Fc, len(Vc)).tolist() == [1] and len(boundary_loops(Fc)) == 0
    assert abs(len(Fc) - 1000) <= 100
    assert np.degrees(corner_angles(Vc, Fc)).min() >= 20


def test_square_corners_are_kept_and_edge_length_target():
    n = 60
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    V = np.stack([x.ravel(), y.ravel(), (0.1 * np.sin(3 * x) * np.cos(2 * y)).ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    Vc, Fc, info = coarsen_mesh(V, F, target_edge_length=0.08)
    _check_manifold(Vc, Fc)
    assert len(boundary_loops(Fc)) == 1
    for corner in V[[0, n - 1, n * n - n, n * n - 1]]:
        assert np.min(np.linalg.norm(Vc - corner, axis=1)) < 1e-12
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
    expect = 4 * area / (math.sqrt(3) * 0.08 ** 2)
    assert abs(len(Fc) / expect - 1) < 0.1
    assert np.degrees(corner_angles(Vc, Fc)).min() >= 20


def test_collapse_fallback_decimation_keeps_topology(meshes):
    """The boundary-aware fallback (used when the library damages boundaries at every budget)."""
    V, F = _annulus(n_theta=96, n_r=12)
    Vd, Fd = decimate_by_collapse(V, F, 400)
    _check_manifold(Vd, Fd)
    assert len(boundary_loops(Fd)) == 2 and genus(Fd, len(Vd)).tolist() == [0]
    assert len(Fd) <= 1.2 * 400
    # boundary vertices are input boundary vertices (boundary edges collapse along the boundary)
    rad = np.linalg.norm(Vd[np.concatenate(boundary_loops(Fd)), :2], axis=1)
    assert np.all(np.isclose(rad, 1.0) | np.isclose(rad, 2.0))


def _sphere_and_debris(scale):
    """An icosphere (5,120 faces) and, 3 radii away, a tetrahedron of edge ``scale``: a scan's debris."""
    s = trimesh.creation.icosphere(4)
    tet = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]) * scale + [3.0, 0, 0]
    V = np.concatenate([s.vertices, tet])
    F = np.concatenate([s.faces, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]) + len(s.vertices)])
    return V, F.astype(np.int64)


def _doubled(F):
    S = np.sort(F, axis=1)
    return len(S) - len(np.unique(S, axis=0))


@pytest.mark.parametrize("scale", [0.02, 0.1])
def test_a_small_closed_part_is_not_flattened_into_two_faces(scale):
    """Decimating and remeshing leave a tiny closed part a tetrahedron (4 faces), not a "pillow" of two
    faces on the same three vertices, which keeps the topology signature but breaks the flow."""
    V, F = _sphere_and_debris(scale)
    Vc, Fc, _ = coarsen_mesh(V, F, target_faces=500)
    _check_manifold(Vc, Fc)
    assert _doubled(Fc) == 0
    from pipeline.geometry.core.topology import connected_components

    sizes = np.bincount(connected_components(Fc, len(Vc))[1][Fc[:, 0]])
    assert sorted(sizes)[0] == 4 and abs(sorted(sizes)[1] - 500) <= 50


def test_decimations_keep_a_tetrahedron():
    """The library's result and the collapse fallback alone, on the same input."""
    from pipeline.geometry.core.topology import doubled_faces

    V, F = _sphere_and_debris(0.02)
    for Vd, Fd in (decimate_quadric(V, F, 500), decimate_by_collapse(V, F, 500)):
        _check_manifold(Vd, Fd)
        assert doubled_faces(Fd) == _doubled(Fd) == 0 and len(Fd) < len(F)
    assert doubled_faces(np.array([[0, 1, 2], [0, 2, 1], [0, 1, 3]])) == 1


def test_clean_slivers_fixes_needles_and_leaves_good_meshes_alone():
    n = 12
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    V = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    Vg, Fg = clean_slivers(V, F, min_angle_deg=20.0)  # right isosceles triangles: 45° minimum
    np.testing.assert_array_equal(Vg, V)
    np.testing.assert_array_equal(Fg, F)
    # pull two interior vertices almost onto neighbours: needles and caps
    Vb = V.copy()
    Vb[idx[5, 5]] = V[idx[5, 6]] + [-0.004, 0.001, 0]
    Vb[idx[8, 3]] = 0.5 * (V[idx[8, 2]] + V[idx[9, 3]]) + [0.003, -0.002, 0]
    assert np.degrees(corner_angles(Vb, F)).min() < 5
    Vc, Fc = clean_slivers(Vb, F, min_angle_deg=20.0, reference=(V, F))
    _check_manifold(Vc, Fc)
    assert len(boundary_loops(Fc)) == 1 and genus(Fc, len(Vc)).tolist() == [0]
    assert np.degrees(corner_angles(Vc, Fc)).min() >= 20
    assert len(Fc) < len(F)  # never refines


def test_read_only_input_arrays_are_accepted(meshes):
    """Artifacts hand out read-only arrays; the result must not depend on that."""
    V, F = welded_mesh(meshes / "spot.obj")
    Vr, Fr = V.copy(), F.copy()
    Vr.flags.writeable = False
    Fr.flags.writeable = False
    a = coarsen_mesh(Vr, Fr, target_faces=1000)
    b = coarsen_mesh(V, F, target_faces=1000)
    assert a[2]["decimation"] == b[2]["decimation"] == "quadric"
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()


def test_boundary_corners_of_a_coarse_square_and_a_round_hole():
    """The corners of a two-triangle square are its four vertices (each turns 90°, as does every vertex
    of the loop: the loop's typical turning is measured along its length, where it is straight); a
    densely sampled disk's rim turns evenly and has none; a square sampled densely keeps its four."""
    from pipeline.geometry.remeshing.relaxation import boundary_corners

    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    assert boundary_corners(V, F, 0.05, 50.0).tolist() == [0, 1, 2, 3]
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    Vd = np.vstack([[0, 0, 0], np.column_stack([np.cos(t), np.sin(t), np.zeros(64)])])
    Fd = np.column_stack([np.zeros(64, int), 1 + np.arange(64), 1 + (np.arange(64) + 1) % 64])
    assert len(boundary_corners(Vd, Fd, 0.1, 50.0)) == 0
    side = np.linspace(0, 1, 9)[:-1]
    rim = np.vstack([np.column_stack([side, 0 * side]), np.column_stack([1 + 0 * side, side]),
                     np.column_stack([1 - side, 1 + 0 * side]), np.column_stack([0 * side, 1 - side])])
    Vs = np.vstack([[0.5, 0.5, 0], np.column_stack([rim, np.zeros(len(rim))])])
    Fs = np.column_stack([np.zeros(len(rim), int), 1 + np.arange(len(rim)), 1 + (np.arange(len(rim)) + 1) % len(rim)])
    corners = boundary_corners(Vs, Fs, 0.1, 50.0)
    assert sorted(map(tuple, Vs[corners, :2].round(9).tolist())) == [(0, 0), (0, 1), (1, 0), (1, 1)]
