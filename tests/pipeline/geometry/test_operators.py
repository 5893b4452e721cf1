"""Operators against independent references (libigl, gpytoolbox) and their defining properties.

libigl and gpytoolbox are test-only oracles here (the ``test`` extra of pyproject).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.errors import DegenerateMeshError
from pipeline.geometry import operators as ops
from pipeline.geometry.core.topology import boundary_vertex_mask, nonmanifold_vertices
from pipeline.geometry.core.quantities import vertex_areas

import gpytoolbox as gpy  # noqa: E402  (test dependencies: independent oracles)
import igl  # noqa: E402

from tests.meshdata import MESHES  # noqa: E402
TOL = 1e-10


# ---------------------------------------------------------------------------------------------
# test meshes
# ---------------------------------------------------------------------------------------------


def planar_with_holes(N=24, jitter=0.25, seed=0, remove_ears=True):
    """Jittered grid on [0,1]² with two round holes; 2-D coordinates, CCW faces, manifold.

    Alternating diagonals (N even) keep the square's corners free of ear triangles; ears left on
    the hole boundaries are peeled off when ``remove_ears``.
    """
    rng = np.random.default_rng(seed)
    g = np.arange(N + 1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    P = np.c_[X.ravel(), Y.ravel()].astype(float) / N
    inner = (X.ravel() > 0) & (X.ravel() < N) & (Y.ravel() > 0) & (Y.ravel() < N)
    P[inner] += rng.uniform(-jitter, jitter, (inner.sum(), 2)) / N
    vid = lambda i, j: i * (N + 1) + j  # noqa: E731
    F = []
    for i in range(N):
        for j in range(N):
            a, b, c, d = vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)
            if (i + j) % 2 == 0:
                F += [[a, b, c], [a, c, d]]
            else:
                F += [[a, b, d], [b, c, d]]
    F = np.array(F, dtype=np.int64)
    cen = P[F].mean(axis=1)
    holes = [((0.3, 0.35), 0.13), ((0.68, 0.62), 0.1)]
    keep = np.ones(len(F), bool)
    for c, r in holes:
        keep &= np.linalg.norm(cen - np.array(c), axis=1) > r
    F = F[keep]
    while remove_ears:
        b = boundary_vertex_mask(F, len(P))
        ear = b[F].all(axis=1)
        if not ear.any():
            break
        F = F[~ear]
    used, F = np.unique(F, return_inverse=True)
    F = F.reshape(-1, 3)
    P = P[used]
    assert len(nonmanifold_vertices(F, len(P))) == 0
    return P, F.astype(np.int64)


def embed(P, seed=1):
    """Planar 2-D points rotated into a random plane of R³."""
    Qm, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return np.c_[P, np.zeros(len(P))] @ Qm.T + np.array([0.3, -1.0, 2.0])


def load_obj(name):
    import trimesh

    m = trimesh.load(MESHES / name, process=False, force="mesh")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


@functools.lru_cache(maxsize=None)
def mesh(name):
    if name == "plane2d":
        return planar_with_holes()
    if name == "plane3d":
        P, F = planar_with_holes()
        return embed(P), F
    if name == "icosphere":
        V, F = gpy.icosphere(3)
        return V, F.astype(np.int64)
    if name in ("bunny", "mountain", "cone", "hemisphere"):
        return load_obj(name + ".obj")
    raise KeyError(name)


ORACLE_MESHES = ["plane2d", "plane3d", "icosphere", "bunny", "mountain"]


def rel(A, B):
    A, B = sp.csr_matrix(A), sp.csr_matrix(B)
    assert A.shape == B.shape
    return spla.norm(A - B) / spla.norm(B)


def as3(V):
    return V if V.shape[1] == 3 else np.c_[V, np.zeros(len(V))]


# ---------------------------------------------------------------------------------------------
# oracles
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ORACLE_MESHES)
def test_cotan_and_mass_match_libigl(name):
    V, F = mesh(name)
    assert rel(ops.cotan_laplacian(V, F), igl.cotmatrix(as3(V), F)) <= TOL
    T = igl.MassMatrixType
    for kind, t in [
        ("voronoi", T.MASSMATRIX_TYPE_VORONOI),
        ("barycentric", T.MASSMATRIX_TYPE_BARYCENTRIC),
        ("full", T.MASSMATRIX_TYPE_FULL),
    ]:
        assert rel(ops.mass_matrix(V, F, kind), igl.massmatrix(as3(V), F, t)) <= TOL, kind
    # the lumped diagonals are the shared per-vertex areas
    for kind in ("voronoi", "barycentric"):
        d = ops.mass_matrix(V, F, kind).diagonal()
        np.testing.assert_allclose(d, vertex_areas(as3(V), F, kind=kind), rtol=1e-12)


@pytest.mark.parametrize("name", ORACLE_MESHES)
def test_laplacian_energy_matches_gpytoolbox(name):
    V, F = mesh(name)
    assert rel(ops.laplacian_energy(V, F), gpy.biharmonic_energy(as3(V), F)) <= TOL


@pytest.mark.parametrize("name", ORACLE_MESHES)
def test_hessian_energy_matches_libigl_and_gpytoolbox(name):
    V, F = mesh(name)
    Q = ops.hessian_energy(V, F)
    assert rel(Q, igl.hessian_energy(as3(V), F)) <= TOL
    assert rel(Q, gpy.biharmonic_energy(as3(V), F, bc="hessian")) <= TOL


@pytest.mark.parametrize("name", ORACLE_MESHES)
def test_curved_hessian_energy_matches_libigl(name):
    V, F = mesh(name)
    Q = ops.curved_hessian_energy(V, F)
    R = igl.curved_hessian_energy(as3(V), F)
    # libigl sizes its result max(F)+1; our meshes reference every vertex, so sizes agree
    assert R.shape == Q.shape
    assert rel(Q, R) <= TOL
    assert rel(Q, gpy.biharmonic_energy(as3(V), F, bc="curved_hessian")) <= TOL


def test_dirichlet_variant_is_interior_multiplier():
    V, F = mesh("plane2d")
    L = igl.cotmatrix(as3(V), F)
    m = igl.massmatrix(as3(V), F, igl.MassMatrixType.MASSMATRIX_TYPE_VORONOI).diagonal()
    inner = np.flatnonzero(~boundary_vertex_mask(F, len(V)))
    LI = L[inner]
    ref = LI.T @ sp.diags(1 / m[inner]) @ LI
    assert rel(ops.laplacian_energy(V, F, boundary="dirichlet"), ref) <= TOL
    # closed surface: both variants coincide
    Vs, Fs = mesh("icosphere")
    assert rel(ops.laplacian_energy(Vs, Fs, "dirichlet"), ops.laplacian_energy(Vs, Fs)) <= 1e-14


# ---------------------------------------------------------------------------------------------
# properties
# ---------------------------------------------------------------------------------------------

ENERGIES = {
    "laplacian": lambda V, F: ops.laplacian_energy(V, F),
    "hessian": ops.hessian_energy,
    "curved_hessian": ops.curved_hessian_energy,
}


@pytest.mark.parametrize("name", ["plane2d", "icosphere", "bunny", "mountain"])
@pytest.mark.parametrize("energy", sorted(ENERGIES))
def test_symmetric_and_constants_in_kernel(name, energy):
    V, F = mesh(name)
    Q = ENERGIES[energy](V, F)
    assert abs(Q - Q.T).max() == 0.0
    one = np.ones(Q.shape[0])
    assert np.abs(Q @ one).max() <= 1e-10 * abs(Q).sum(axis=1).max()


def _spectrum(Q):
    return np.linalg.eigvalsh(Q.toarray())


def _nullity(w, rtol=1e-9):
    return int(np.sum(np.abs(w) <= rtol * np.abs(w).max()))


@pytest.fixture(scope="module")
def small_plane():
    return planar_with_holes(N=14, seed=3)


@pytest.mark.parametrize("energy", sorted(ENERGIES))
def test_psd_and_null_space_planar(small_plane, energy):
    P, F = small_plane
    assert not boundary_vertex_mask(F, len(P))[F].all(axis=1).any()  # no ears
    Q = ENERGIES[energy](P, F)
    w = _spectrum(Q)
    assert w.min() >= -1e-10 * w.max()
    expected = {"laplacian": 1, "hessian": 3, "curved_hessian": 3}[energy]
    assert _nullity(w) == expected
    if expected == 3:  # and the null space is the affine functions
        for u in (np.ones(len(P)), P[:, 0], P[:, 1]):
            assert np.abs(Q @ u).max() <= 1e-9 * w.max() * np.abs(u).max()


@pytest.mark.parametrize("name", ["icosphere", "cone", "hemisphere"])
@pytest.mark.parametrize("energy", sorted(ENERGIES))
def test_psd_and_null_space_closed(name, energy):
    V, F = mesh(name) if name != "icosphere" else (gpy.icosphere(2)[0], gpy.icosphere(2)[1].astype(np.int64))
    w = _spectrum(ENERGIES[energy](V, F))
    assert w.min() >= -1e-10 * w.max()
    assert _nullity(w) == 1


def test_hessian_energies_planar_2d_equals_3d():
    P, F = mesh("plane2d")
    V3 = embed(P)
    for f in (ops.hessian_energy, ops.curved_hessian_energy, ops.laplacian_energy):
        assert rel(f(V3, F), f(P, F)) <= 1e-11


def test_curved_hessian_is_intrinsic():
    """Invariant under rigid motions and under folding a flat mesh along a line of edges."""
    N = 12
    g = np.arange(N + 1) / N
    X, Y = np.meshgrid(g, g, indexing="ij")
    P = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    vid = lambda i, j: i * (N + 1) + j  # noqa: E731
    F = np.array(
        [[vid(i, j), vid(i + 1, j), vid(i + 1, j + 1)] for i in range(N) for j in range(N)]
        + [[vid(i, j), vid(i + 1, j + 1), vid(i, j + 1)] for i in range(N) for j in range(N)],
        dtype=np.int64,
    )
    Q = ops.curved_hessian_energy(P, F)
    # fold the half x > 1/2 by 70 degrees about the grid line x = 1/2 (an exact isometry)
    folded = P.copy()
    right = P[:, 0] > 0.5
    a = np.radians(70.0)
    dx = P[right, 0] - 0.5
    folded[right, 0] = 0.5 + dx * np.cos(a)
    folded[right, 2] = dx * np.sin(a)
    assert rel(ops.curved_hessian_energy(folded, F), Q) <= 1e-12
    assert rel(ops.curved_hessian_energy(embed(P[:, :2], seed=7), F), Q) <= 1e-12
    # ... while the naive extension is extrinsic and changes
    assert rel(ops.hessian_energy(folded, F), ops.hessian_energy(P, F)) > 1e-3


def test_lowest_eigenvalue_on_icosphere_is_four(capsys):
    """Unit sphere: E_H(u) = ∫(Δu)² on a closed surface, so the first non-zero eigenvalue of
    Qx = λMx (full mass matrix) is (l(l+1))² = 4 for l = 1, with multiplicity 3."""
    V, F = gpy.icosphere(5)
    Q = ops.curved_hessian_energy(V, F)
    M = ops.mass_matrix(V, F, "full")
    w = np.sort(spla.eigsh(Q.tocsc(), k=5, M=M.tocsc(), sigma=-0.1, return_eigenvectors=False))
    with capsys.disabled():
        print(f"\nicosphere(5), {len(F)} faces: eigenvalues {np.array2string(w, precision=5)}")
    assert abs(w[0]) < 1e-8
    np.testing.assert_allclose(w[1:4], 4.0, rtol=5e-3)


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------

PUBLIC = [
    ops.cotan_laplacian,
    ops.mass_matrix,
    ops.laplacian_energy,
    ops.hessian_energy,
    ops.curved_hessian_energy,
]


@pytest.mark.parametrize("f", PUBLIC, ids=lambda f: f.__name__)
def test_degenerate_input_raises(f):
    V, F = mesh("icosphere")
    Vz = V.copy()
    Vz[F[0, 2]] = 0.5 * (Vz[F[0, 0]] + Vz[F[0, 1]])  # collinear -> zero-area face
    with pytest.raises(DegenerateMeshError, match="zero area"):
        f(Vz, F)
    with pytest.raises(DegenerateMeshError, match="not referenced"):
        f(np.vstack([V, [[5.0, 5.0, 5.0]]]), F)
    with pytest.raises(ValueError):
        f(V, F + len(V))
    Vn = V.copy()
    Vn[0, 0] = np.nan
    with pytest.raises(ValueError):
        f(Vn, F)


def test_curved_hessian_needs_oriented_manifold():
    V, F = mesh("icosphere")
    Fi = F.copy()
    Fi[0] = Fi[0, ::-1]
    with pytest.raises(DegenerateMeshError, match="inconsistently"):
        ops.curved_hessian_energy(V, Fi)
    e = F[0, :2]
    Vx = np.vstack([V, [[3.0, 3.0, 3.0]]])
    Fx = np.vstack([F, [[e[0], e[1], len(V)]]])
    with pytest.raises(DegenerateMeshError, match="more than two faces"):
        ops.curved_hessian_energy(Vx, Fx)
