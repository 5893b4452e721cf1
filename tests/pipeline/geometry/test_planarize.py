"""Planar-quad strips (pipeline.geometry.rulings.planarize): the measure against an independent line-line
distance, the constraint's gradient against finite differences, the projection against the best-fit-plane
projection of a single quad (the exact nearest coplanar quad), the move cap, invariances, shared points,
and a no-op on exact discrete developables."""

import numpy as np
import pytest

from pipeline.artifacts import MeshArtifact
from pipeline.engine import StageContext
from pipeline.geometry.rulings import planarize as PL
from stages import strips
from tests import ruled_meshes as rm


def _strip(k=16, noise=1e-2, seed=0):
    """Rails of a wave generalised cylinder (planar quads) plus noise: ``(X (2k,3), quads (k-1,4))``."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 3, k)
    A = np.stack([t, 0.4 * np.sin(2 * t), np.zeros(k)], 1)
    B = A + [0.2, 0.1, 1.5]
    X = np.vstack([A, B]) + rng.normal(scale=noise, size=(2 * k, 3))
    ia = np.arange(k)
    return X, np.stack([ia[:-1], k + ia[:-1], k + ia[1:], ia[1:]], 1)


def _line_distance_reference(P):
    """Distance between the lines a + s (c − a) and b + t (d − b) by solving the 2×2 least squares for
    (s, t) directly (independent of the triple-product formula)."""
    out = []
    for a, b, c, d in P:
        M = np.stack([c - a, -(d - b)], 1)
        st, *_ = np.linalg.lstsq(M, b - a, rcond=None)
        out.append(np.linalg.norm(a + st[0] * (c - a) - (b + st[1] * (d - b))))
    return np.array(out)


def _random_rotation(rng):
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def test_quad_planarity_matches_line_distance_and_vanishes_on_planar_quads():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(50, 4, 3))
    assert np.allclose(PL.diagonal_distance(P), _line_distance_reference(P), rtol=1e-9, atol=1e-12)
    mean = 0.5 * (np.linalg.norm(P[:, 2] - P[:, 0], axis=1) + np.linalg.norm(P[:, 3] - P[:, 1], axis=1))
    assert np.allclose(PL.quad_planarity(P), _line_distance_reference(P) / mean, rtol=1e-9)
    flat = P.copy()
    flat[:, :, 2] = 0.0                               # every quad in the plane z = 0
    assert PL.quad_planarity(flat).max() < 1e-14
    tri = P.copy()
    tri[:, 3] = tri[:, 0]                             # a repeated corner: a triangle, planar
    assert PL.quad_planarity(tri).max() < 1e-12
    # the square with a corner lifted by h: diagonals (t, t, t h) and (1 − s, s, 0) are h/2 apart
    h = 0.1
    sq = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, h], [0, 1, 0]]], float)
    assert PL.diagonal_distance(sq)[0] == pytest.approx(_line_distance_reference(sq)[0], rel=1e-12)


def test_coplanarity_gradient_matches_finite_differences():
    X, quads = _strip(noise=5e-2)
    g, G = PL.coplanarity(X, quads)
    e = 1e-6
    for i in (0, 5, 11):
        for c in range(4):
            for d in range(3):
                Xp, Xm = X.copy(), X.copy()
                Xp[quads[i, c], d] += e
                Xm[quads[i, c], d] -= e
                fd = (PL.coplanarity(Xp, quads)[0][i] - PL.coplanarity(Xm, quads)[0][i]) / (2 * e)
                assert fd == pytest.approx(G[i, c, d], rel=1e-6, abs=1e-9)


def test_single_quad_goes_to_its_best_fit_plane():
    """The nearest coplanar quad (least squares over the four corners) is the projection onto the
    best-fit plane; the Gauss–Newton projection finds it."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        X = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float) + rng.normal(scale=0.05, size=(4, 3))
        res = PL.planarize_quads(X, np.array([[0, 1, 2, 3]]), max_move=1.0)
        c = X.mean(axis=0)
        n = np.linalg.svd(X - c)[2][-1]
        ref = X - np.outer((X - c) @ n, n)
        assert np.allclose(res.X, ref, atol=1e-9)
        assert PL.quad_planarity(res.X[None])[0] < 1e-12


def test_noisy_strip_becomes_planar_within_the_move_cap():
    X, quads = _strip(noise=1e-2)
    assert PL.quad_planarity(X[quads]).max() > 1e-3
    res = PL.planarize_quads(X, quads, max_move=1.0)
    assert PL.quad_planarity(res.X[quads]).max() < 1e-9 and not res.released.any()
    assert np.allclose(res.move, np.linalg.norm(res.X - X, axis=1))
    # least squares: no larger than the noise that made the quads non-planar (a few σ)
    assert res.move.max() < 3e-2
    # a cap below the needed moves: never exceeded; the quads kept are planar, the released ones as they were
    cap = 0.5 * res.move.max()
    small = PL.planarize_quads(X, quads, max_move=cap)
    assert small.move.max() <= cap * (1 + 1e-12)
    assert small.released.any()
    kept = ~small.released
    assert PL.quad_planarity(small.X[quads[kept]]).max(initial=0) < 1e-6


def test_planar_strips_are_left_bit_for_bit():
    X, quads = _strip(noise=0.0)
    res = PL.planarize_quads(X, quads, max_move=1.0)
    assert np.array_equal(res.X, X) and res.move.max() == 0
    # a planar group next to a non-planar one: the planar group is untouched
    Y, q2 = _strip(noise=1e-2, seed=3)
    Z = np.vstack([X, Y + [10.0, 0, 0]])
    both = np.vstack([quads, q2 + len(X)])
    res = PL.planarize_quads(Z, both, max_move=1.0)
    assert np.array_equal(res.X[:len(X)], X) and PL.quad_planarity(res.X[both]).max() < 1e-9


def test_rigid_motion_and_scale_invariance():
    rng = np.random.default_rng(4)
    X, quads = _strip(noise=1e-2)
    R, t, s = _random_rotation(rng), rng.normal(size=3), 3.7
    a = PL.planarize_quads(X, quads, max_move=1.0)
    b = PL.planarize_quads(s * X @ R.T + t, quads, max_move=s * 1.0)
    assert np.allclose(b.X, s * a.X @ R.T + t, atol=1e-9 * s)
    cap = 0.5 * a.move.max()
    a, b = PL.planarize_quads(X, quads, cap), PL.planarize_quads(s * X @ R.T + t, quads, s * cap)
    assert np.array_equal(a.released, b.released) and np.allclose(b.X, s * a.X @ R.T + t, atol=1e-9 * s)


def _arrays(ends, patches):
    """A minimal strips ``arrays`` dict: ``ends (k,2,3)``, ``patches`` lists of (ruling, reversed)."""
    rulings = [r for p in patches for r, _ in p]
    rev = [f for p in patches for _, f in p]
    points = ends.reshape(-1, 3)
    return {"ruling_ends": ends, "patch_rulings": np.array(rulings), "patch_reversed": np.array(rev, bool),
            "patch_ptr": np.concatenate([[0], np.cumsum([len(p) for p in patches])]),
            "ruling_points": points, "ruling_point_ptr": np.arange(0, len(points) + 1, 2),
            "ruling_straightness": np.zeros(len(ends)),
            "strip_planarity": np.zeros(sum(len(p) - 1 for p in patches))}


def test_patches_sharing_a_ruling_move_it_together():
    """Two patches share ruling 3 (the second reads it backwards): the shared ends move once, so both
    patches' quads are planar and the shared ruling is one line."""
    X, _ = _strip(k=7, noise=1e-2, seed=5)
    ends = np.stack([X[:7], X[7:]], 1)
    arrays = _arrays(ends, [[(0, False), (1, False), (2, False), (3, False)],
                            [(3, True), (4, True), (5, True), (6, True)]])
    up, m = PL.planarize_strip_arrays(arrays, max_move=1.0)
    E = up["ruling_ends"]
    for ids, flip in (([0, 1, 2, 3], 0), ([3, 4, 5, 6], 1)):
        A, B = E[ids, flip], E[ids, 1 - flip]
        assert PL.quad_planarity(PL.strip_quads(A, B)).max() < 1e-9
    assert m["quad_planarity_max_before"] > 1e-3 and m["quad_planarity_max"] < 1e-9
    assert m["planarize_move_max"] == pytest.approx(up["ruling_end_move"].max())
    # the polylines still run end to end, the planarity array is that of the moved quads
    ptr = arrays["ruling_point_ptr"]
    assert np.array_equal(up["ruling_points"][ptr[:-1]], E[:, 0]) and np.array_equal(up["ruling_points"][ptr[1:] - 1], E[:, 1])
    assert up["strip_planarity"].max() < 1e-9


@pytest.mark.parametrize("mesh", ["cylinder", "cone", "tangent", "wave", "folded"])
def test_strips_stage_leaves_exact_developables_unchanged(tmp_path, mesh):
    V, F = {"cylinder": lambda: rm.cylinder(k=32, rows=4), "cone": lambda: rm.cone(k=24, rows=4),
            "tangent": lambda: rm.tangent_developable(k=40, rows=3),
            "wave": lambda: rm.generalised_cylinder(k=40, rows=3), "folded": rm.folded_sheet}[mesh]()
    art = {p: strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(dihedral_tol_deg=1e-3, planarize=p),
                         StageContext(workdir=tmp_path)) for p in (False, True)}
    off, on = art[False].arrays, art[True].arrays
    for key in off:
        assert np.array_equal(off[key], on[key]), key
    assert np.all(on["ruling_end_move"] == 0) and art[True].metrics["planarize_move_max"] == 0


def test_strips_stage_planarizes_a_noisy_cylinder(tmp_path):
    V, F = rm.cylinder(k=32, rows=4)
    V = V + np.random.default_rng(0).normal(scale=1e-3, size=V.shape)
    cfg = dict(dihedral_tol_deg=None, planarize_max_move=2e-3)
    on = strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(**cfg), StageContext(workdir=tmp_path))
    off = strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(**cfg, planarize=False),
                     StageContext(workdir=tmp_path))
    m, a = on.metrics, on.arrays
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    assert m["quad_planarity_max_before"] == pytest.approx(off.metrics["quad_planarity_max"])
    assert m["quad_planarity_max_before"] > 1e-4 and m["quad_planarity_max"] < 1e-9
    assert m["planarity_error_max"] < 1e-9 * diag < off.metrics["planarity_error_max"]
    assert 0 < m["planarize_move_max"] <= 2e-3 * diag * (1 + 1e-12)
    assert np.linalg.norm(a["ruling_ends"] - off.arrays["ruling_ends"], axis=2).max() == pytest.approx(
        m["planarize_move_max"])
    ptr, P = a["ruling_point_ptr"], a["ruling_points"]
    assert np.array_equal(P[ptr[:-1]], a["ruling_ends"][:, 0]) and np.array_equal(P[ptr[1:] - 1], a["ruling_ends"][:, 1])
    assert m["strips"] == off.metrics["strips"] and m["strip_area_share"] == off.metrics["strip_area_share"]
    # straightness: the mesh chain's distance to the moved line, bounded by the old one plus the end move
    chain = [V[a["ruling_vertices"][a["ruling_ptr"][r]:a["ruling_ptr"][r + 1]]] for r in range(len(a["ruling_ends"]))]
    e = a["ruling_ends"]
    d = (e[:, 1] - e[:, 0]) / np.linalg.norm(e[:, 1] - e[:, 0], axis=1, keepdims=True)
    measured = np.array([np.linalg.norm(np.cross(c - e[r, 0], d[r]), axis=1).max() for r, c in enumerate(chain)])
    assert np.all(measured <= a["ruling_straightness"] + 1e-12)
    assert np.allclose(a["ruling_straightness"], off.arrays["ruling_straightness"] + a["ruling_end_move"].max(axis=1))
