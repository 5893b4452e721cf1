"""Union cover of a mesh by surface pieces: overlaps count once, pieces beside the mesh not at all."""

import numpy as np
import pytest

from pipeline.geometry.core.coverage import area_samples, covered_share, outline_edges
from pipeline.geometry.core.quantities import face_areas

SIGMA = np.sqrt(0.25 / 20_000)          # standard error of a sampled share


def grid(x0=0.0, x1=1.0, n=12, m=10, z=0.0):
    """A triangulated rectangle [x0, x1] × [0, 1] at height z."""
    x, y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(0.0, 1.0, m), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)
    i = np.arange(n * m).reshape(n, m)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    return V, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def joined(*pieces):
    """Pieces as one triangle set, each with its own vertices (nothing shared between pieces)."""
    Vs, Fs, off = [], [], 0
    for V, F in pieces:
        Vs.append(V)
        Fs.append(F + off)
        off += len(V)
    return np.concatenate(Vs), np.concatenate(Fs)


def test_area_samples_are_uniform_by_area():
    V, F = grid(n=3, m=2)
    V = V * [3.0, 1.0, 1.0]                              # 3 × 1 rectangle
    P = area_samples(V, F, 20_000)
    assert np.all((P[:, 0] >= 0) & (P[:, 0] <= 3) & (P[:, 1] >= 0) & (P[:, 1] <= 1))
    assert np.mean(P[:, 0] < 1.0) == pytest.approx(1 / 3, abs=4 * SIGMA)
    assert np.mean(P[:, 1] < 0.25) == pytest.approx(0.25, abs=4 * SIGMA)


def test_outline_edges_of_a_grid_are_its_border():
    V, F = grid(n=4, m=3)
    on = outline_edges(F)
    assert on.sum() == 2 * (3 + 2)                       # the rectangle's border edges, each once
    # an outline edge has both ends on the border
    opposite = [(1, 2), (2, 0), (0, 1)]
    for f, i in zip(*np.nonzero(on)):
        p, q = V[F[f, opposite[i][0]]], V[F[f, opposite[i][1]]]
        for x in (p, q):
            assert min(x[0], 1 - x[0], x[1], 1 - x[1]) < 1e-12


def test_overlapping_pieces_count_once():
    """Two pieces over [0, 0.6] and [0.4, 1] of a unit square: their areas sum to 1.2 of the mesh's,
    their union is all of it; the left one alone covers 0.6; a piece beside the mesh covers nothing."""
    V, F = grid()
    left, right = grid(0.0, 0.6, 8, 10), grid(0.4, 1.0, 7, 11)
    PV, PF = joined(left, right)
    assert face_areas(PV, PF).sum() == pytest.approx(1.2)
    assert covered_share(V, F, PV, PF, 1e-6) == pytest.approx(1.0, abs=1e-9)
    assert covered_share(V, F, *left, 1e-6) == pytest.approx(0.6, abs=4 * SIGMA)
    beside = grid(1.5, 2.5, 5, 5)
    assert covered_share(V, F, *beside, 1e-6) == 0.0


def test_tolerance_and_rigid_motion():
    """A piece lifted by h covers the mesh under it only when h ≤ tol; turning and moving both the mesh
    and the pieces changes nothing."""
    V, F = grid()
    half = grid(0.0, 0.5, 6, 10, z=0.01)
    assert covered_share(V, F, *half, 0.02) == pytest.approx(0.5, abs=4 * SIGMA)
    assert covered_share(V, F, *half, 0.005) == 0.0
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    move = lambda X: X @ Q.T + [2.0, -1.0, 0.5]          # noqa: E731
    assert covered_share(move(V), F, move(half[0]), half[1], 0.02) == pytest.approx(
        covered_share(V, F, *half, 0.02), abs=1e-12)


def test_curved_mesh_covered_by_its_own_faces():
    """A half cylinder covered by the faces of its first third (same triangles): a third of it."""
    t, z = np.meshgrid(np.linspace(0, np.pi, 31), np.linspace(0, 2, 9), indexing="ij")
    V = np.stack([np.cos(t).ravel(), np.sin(t).ravel(), z.ravel()], 1)
    i = np.arange(t.size).reshape(t.shape)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    third = np.isin(F, i[:11].ravel()).all(axis=1)
    assert covered_share(V, F, V, F[third], 1e-9) == pytest.approx(third.sum() / len(F), abs=4 * SIGMA)


def test_quads_over_a_larger_patch_are_found_and_partial_overlaps_kept():
    """Patch 0: two quads over [0, 1] × [0, 1]; patch 1: one quad over [0.5, 1.5] (half over patch 0:
    kept); patch 2: a copy of patch 0's second quad lifted by less than the tolerance (all over it:
    found), and lifted by more (kept). The larger patch is taken first whatever the labels."""
    from pipeline.geometry.core.coverage import quads_covered_by_others

    def quad(x0, x1, z=0.0):
        return np.array([[x0, 0, z], [x0, 1, z], [x1, 1, z], [x1, 0, z]], float)

    X = np.concatenate([quad(0, 0.5), quad(0.5, 1), quad(0.5, 1.5), quad(0.5, 1, 1e-4), quad(0.5, 1, 1e-2)])
    quads = np.arange(20).reshape(5, 4)
    group = np.array([7, 7, 1, 3, 4])
    found = quads_covered_by_others(X, quads, group, tol=1e-3)
    assert found.tolist() == [False, False, False, True, False]
    # relabelled so that the big patch comes last by label: still taken first (more quads)
    assert quads_covered_by_others(X, quads, np.array([9, 9, 1, 2, 3]), tol=1e-3).tolist() == found.tolist()
