"""Thin walls: the probe through the wall, the split into the wall's two sides, and the outer side kept,
on hollow shells and plates built with known sides, and on the bundled solid meshes."""

import numpy as np
import pytest
import trimesh

from pipeline.geometry.core.quantities import face_areas, face_normals
from pipeline.geometry.core.topology import boundary_loops, topology_signature
from pipeline.geometry.remeshing.scan_repair import coarse_edge_length
from pipeline.geometry.remeshing.thin_walls import keep_outer_wall, thin_wall_share, wall_probe
from tests.meshdata import MESHES, read_obj_geometry


def hollow_ball(thickness=0.05, subdivisions=3):
    """Two concentric spheres, the inner one facing inwards: a closed hollow ball (two parts)."""
    s = trimesh.creation.icosphere(subdivisions)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    return np.concatenate([V, (1 - thickness) * V]), np.concatenate([F, F[:, ::-1] + len(V)]), len(F)


def hollow_cap(thickness=0.04, zcut=0.5, subdivisions=3):
    """A bowl: the unit sphere below z = zcut, a copy scaled by (1 − thickness) facing inwards, and a
    strip of faces joining their rims; one closed part. Returns (V, F, faces of the outer side), the
    outer side's faces first, then the inner side's, then the rim's."""
    s = trimesh.creation.icosphere(subdivisions)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    keep = V[F].mean(axis=1)[:, 2] < zcut
    used = np.unique(F[keep])
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    Vo, Fo, n = V[used], remap[F[keep]], len(used)
    loop = boundary_loops(Fo)[0]
    nxt = np.roll(loop, -1)
    rim = np.concatenate([np.stack([nxt, loop, loop + n], 1), np.stack([nxt, loop + n, nxt + n], 1)])
    return np.concatenate([Vo, (1 - thickness) * Vo]), np.concatenate([Fo, Fo[:, ::-1] + n, rim]), len(Fo)


def face_keys(V, F, decimals=6):
    """Each face as the sorted triple of its corner positions (rounded): a set comparable across
    renumbering."""
    P = np.round(V[F], decimals).tolist()
    return {tuple(sorted(map(tuple, corners))) for corners in P}


def test_the_probe_finds_walls_thinner_than_its_depth():
    """Wall 0.05 thick: every probe 0.1 deep passes through it and lands on the other sphere; no
    probe 0.03 deep does."""
    V, F, k = hollow_ball(0.05)
    thin, across = wall_probe(V, F, 0.1)
    assert thin.all()
    assert np.all(across[:k] >= k) and np.all(across[k:] < k)
    assert thin_wall_share(V, F, 0.1) == 1.0
    assert thin_wall_share(V, F, 0.03) == 0.0


def test_a_hollow_ball_keeps_its_outer_sphere():
    V, F, k = hollow_ball()
    Vk, Fk, dropped = keep_outer_wall(V, F, 0.1)
    assert face_keys(Vk, Fk) == face_keys(V, F[:k])
    A = face_areas(V, F)
    assert dropped == pytest.approx(A[k:].sum() / A.sum())


def test_a_bowl_keeps_its_outer_side_whatever_its_pose():
    """Every face of the outer side is kept and none of the inner side (the rim's faces may go either
    way); the result is one manifold, oriented part with one boundary loop, and the same faces are
    kept after a rotation, a translation and a scaling (with the depth scaled alike)."""
    V, F, k = hollow_cap()
    inner = F[k:k + k]
    Vk, Fk, dropped = keep_outer_wall(V, F, 0.1)
    kept = face_keys(Vk, Fk)
    assert face_keys(V, F[:k]) <= kept and not face_keys(V, inner) & kept
    manifold, oriented, loops, genus, parts = topology_signature(Fk, len(Vk))
    assert manifold and oriented and (loops, genus, parts) == (1, 0, 1)
    A = face_areas(V, F)
    assert A[k:2 * k].sum() / A.sum() <= dropped <= A[k:].sum() / A.sum()
    R = trimesh.transformations.random_rotation_matrix(np.random.default_rng(1).random(3))[:3, :3]
    V2 = 3.0 * V @ R.T + [3.0, -2.0, 5.0]
    Vk2, Fk2, dropped2 = keep_outer_wall(V2, F, 0.3)
    back = (Vk2 - [3.0, -2.0, 5.0]) @ R / 3.0
    assert face_keys(back, Fk2, 5) == face_keys(Vk, Fk, 5)
    assert dropped2 == pytest.approx(dropped)


def test_a_plate_keeps_one_of_its_sides():
    """A 2 × 2 × 0.02 plate: both sides face outwards, so neither is inner; exactly one of them is
    kept whole, with half the area dropped (its own side and half the narrow rim)."""
    b = trimesh.creation.box([2.0, 2.0, 0.02]).subdivide().subdivide().subdivide()
    V, F = np.asarray(b.vertices), np.asarray(b.faces)
    Vk, Fk, dropped = keep_outer_wall(V, F, 0.1)
    nz = face_normals(Vk, Fk)[:, 2]
    top, bottom = int((nz > 0.5).sum()), int((nz < -0.5).sum())
    assert sorted([top, bottom]) == [0, int((face_normals(V, F)[:, 2] > 0.5).sum())]
    assert dropped == pytest.approx(0.5, abs=0.01)


@pytest.mark.parametrize("name", ["spot", "bunny"])
def test_solid_meshes_have_no_thin_walls(name):
    """At half the edge length of a 1500-face coarse mesh the bundled solids have no thin walls (the
    bunny's only thin spot is its ears' rims)."""
    V, F = read_obj_geometry(MESHES / f"{name}.obj")
    assert thin_wall_share(V, F, 0.5 * coarse_edge_length(V, F, 1500)) < 0.05


def test_the_centroid_probe_of_large_meshes_agrees_with_the_exact_one(monkeypatch):
    """Above LOCAL_ABOVE faces the probes take the nearest face centroid for the closest point; on a
    finely meshed bowl (wall 0.04, depth 0.1) and a finely meshed solid sphere both estimates agree."""
    import pipeline.geometry.remeshing.thin_walls as T

    V, F, _ = hollow_cap(subdivisions=5)
    s = trimesh.creation.icosphere(5)
    exact = [T.thin_wall_share(V, F, 0.1), T.thin_wall_share(s.vertices, s.faces, 0.1)]
    monkeypatch.setattr(T, "LOCAL_ABOVE", 1000)
    nearest = [T.thin_wall_share(V, F, 0.1), T.thin_wall_share(s.vertices, s.faces, 0.1)]
    assert exact[0] > 0.95 and nearest[0] > 0.95
    assert exact[1] == nearest[1] == 0.0
