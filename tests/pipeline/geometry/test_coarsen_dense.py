"""Coarsening dense inputs: the working-size decimation first, the same quality bars as from a small
input, and the Hausdorff distance to the dense mesh without a search structure on it."""

import numpy as np
import pytest
import trimesh

from tests.meshdata import welded_mesh
from pipeline.geometry.core.distance import hausdorff_distance
from pipeline.geometry.core.quantities import corner_angles
from pipeline.geometry.core.subdivision import midpoint_subdivide
from pipeline.geometry.core.topology import (
    boundary_loops,
    genus,
    is_consistently_oriented,
    nonmanifold_edges,
    nonmanifold_vertices,
    topology_signature,
)
from pipeline.geometry.remeshing.coarsen import coarsen_mesh, hausdorff_to_dense
from pipeline.geometry.remeshing.decimation import decimate_quadric, decimate_to_working_size


def _scan_like(V, F, rounds, noise=0.05, seed=0):
    """4-1 midpoint subdivided ``rounds`` times, every vertex moved by a Gaussian of ``noise`` x the
    mean edge length (no two faces coplanar, as on a scan)."""
    for _ in range(rounds):
        V, F = midpoint_subdivide(V, F)
    h = float(np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean())
    return V + noise * h * np.random.default_rng(seed).standard_normal(V.shape), F


def _check_manifold(V, F):
    assert len(nonmanifold_edges(F)) == 0
    assert len(nonmanifold_vertices(F, len(V))) == 0
    assert is_consistently_oriented(F)
    assert len(np.unique(F)) == len(V), "no unreferenced vertices"


def _signed_volume(V, F):
    return np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6


@pytest.fixture(scope="module")
def dense_bunny(meshes):
    return _scan_like(*welded_mesh(meshes / "bunny.obj"), rounds=1)  # 278k faces, five holes


@pytest.fixture(scope="module")
def dense_spot(meshes):
    return _scan_like(*welded_mesh(meshes / "spot.obj"), rounds=2)  # 94k faces, closed


@pytest.fixture(scope="module")
def bunny_from_dense(dense_bunny):
    V, F = dense_bunny
    return coarsen_mesh(V, F, target_faces=3000, working_faces=20_000)


def test_dense_bunny_meets_the_bunny_bars(dense_bunny, bunny_from_dense):
    """The bars of the bunny acceptance test (from the 70k-face bunny), from 4x its faces with noise."""
    V, F = dense_bunny
    Vc, Fc, info = bunny_from_dense
    assert 50_000 <= info["working_faces"] <= 2 * 60_000  # max(20k, 20 x target), below 278k / 2
    assert abs(len(Fc) - 3000) <= 300
    _check_manifold(Vc, Fc)
    assert len(boundary_loops(Fc)) == 5 and genus(Fc, len(Vc)).tolist() == [0]
    th = np.degrees(corner_angles(Vc, Fc))
    assert th.min() >= 20.0 and np.mean((th >= 30) & (th <= 90)) >= 0.95
    diag = np.linalg.norm(V.max(0) - V.min(0))
    h = hausdorff_to_dense(V, F, Vc, Fc)
    assert h <= 0.01 * diag
    assert h == hausdorff_distance(V, F, Vc, Fc)  # the oracle, with a search structure on the dense mesh
    assert _signed_volume(Vc, Fc) * _signed_volume(V, F) > 0
    assert abs(_signed_volume(Vc, Fc) / _signed_volume(V, F) - 1) < 0.05


def test_dense_closed_mesh_meets_the_stage_bars(dense_spot):
    """spot 4-1 subdivided twice with noise, to 1200 faces: the bars of the coarsen stage test on spot."""
    V, F = dense_spot
    Vc, Fc, info = coarsen_mesh(V, F, target_faces=1200, working_faces=20_000)
    assert "working_faces" in info and info["working_faces"] <= 2 * 24_000
    assert abs(len(Fc) - 1200) <= 120
    _check_manifold(Vc, Fc)
    assert topology_signature(Fc, len(Vc)) == topology_signature(F, len(V)) == (True, True, 0, 0, 1)
    th = np.degrees(corner_angles(Vc, Fc))
    assert th.min() >= 20.0 and np.mean((th >= 30) & (th <= 90)) >= 0.95
    diag = np.linalg.norm(V.max(0) - V.min(0))
    assert hausdorff_to_dense(V, F, Vc, Fc) <= 0.015 * diag
    assert _signed_volume(Vc, Fc) > 0


def test_a_given_signature_is_the_one_checked(dense_spot):
    """``signature`` stands for the input's topology: a wrong one makes the result fail the check."""
    V, F = dense_spot
    with pytest.raises(RuntimeError, match="changed the topology"):
        coarsen_mesh(V, F, target_faces=1200, working_faces=20_000, iterations=0, signature=(True, True, 0, 1, 1))


def test_working_size_keeps_the_border_and_topology(meshes):
    """Every border vertex of the input stays where it is; a signature the result does not have, or
    a size that is no decimation, gives None."""
    V, F = _scan_like(*welded_mesh(meshes / "mountain.obj"), rounds=1)
    sig = topology_signature(F, len(V))
    Vd, Fd = decimate_to_working_size(V, F, len(F) // 8, sig)
    assert len(Fd) <= 1.1 * (len(F) // 8)
    assert topology_signature(Fd, len(Vd)) == sig
    _check_manifold(Vd, Fd)
    border_in = V[np.concatenate(boundary_loops(F))]
    border_out = Vd[np.concatenate(boundary_loops(Fd))]
    as_set = lambda X: {tuple(x) for x in X.tolist()}
    assert as_set(border_out) == as_set(border_in)
    assert decimate_to_working_size(V, F, len(F) // 8, (True, True, 2, 0, 1)) is None
    assert decimate_to_working_size(V, F, len(F), sig) is None


@pytest.fixture(scope="module")
def dense_and_coarse(dense_spot, meshes):
    """(dense, coarse, oracle distance): closed and open meshes, the coarse mesh moved off the
    dense one (the largest distance then sits anywhere), and an open pair the other way round."""
    V, F = dense_spot
    Vc, Fc = decimate_quadric(V, F, 500)
    R = trimesh.transformations.rotation_matrix(0.05, [1, 2, 3])[:3, :3]
    moved = Vc @ R.T + [0.01, -0.02, 0.005]
    Vm, Fm = welded_mesh(meshes / "mountain.obj")
    Vmc, Fmc = decimate_quadric(Vm, Fm, 300)
    pairs = [((V, F), (Vc, Fc)), ((V, F), (moved, Fc)), ((Vm, Fm), (Vmc, Fmc)), ((Vmc, Fmc), (Vm, Fm))]
    return [(dense, coarse, hausdorff_distance(*dense, *coarse)) for dense, coarse in pairs]


@pytest.mark.parametrize("stride", [1, 5, 16, 10**9])
def test_hausdorff_to_dense_is_hausdorff_distance(dense_and_coarse, stride):
    """Equal to :func:`hausdorff_distance` (a search structure on both meshes), bit for bit, at
    every seed stride (1: every dense vertex exact; 10**9: one seed)."""
    for dense, coarse, oracle in dense_and_coarse:
        assert hausdorff_to_dense(*dense, *coarse, stride=stride) == oracle


@pytest.mark.parametrize("block", [7, 1000, 1 << 18])
def test_longest_edge_is_the_longest_edge(dense_spot, block):
    from pipeline.geometry.core.topology import unique_edges
    from pipeline.geometry.remeshing.coarsen import longest_edge

    V, F = dense_spot
    F = F[:5000]
    E, _ = unique_edges(F)
    expect = float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).max())
    assert longest_edge(V, F, block=block) == pytest.approx(expect, rel=1e-15)
