"""The compiled 3×3 eigen-solver of the covariance energy against LAPACK (``numpy.linalg.eigh``) on
random star matrices, including the degenerate ones of flat stars (double zero eigenvalue) and
hinges, and the covariance energy on a mesh made of flat and hinge stars against the reference
implementation (which uses LAPACK)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.developable import energies as D
from pipeline.geometry.developable import kernels as K
from tests.pipeline.geometry import energies_reference as R

EPS = np.finfo(float).eps


def _unit(X):
    return X / np.linalg.norm(X, axis=-1, keepdims=True)


def _star_matrices(rng, k, d, spread):
    """``k`` matrices ``Σ_f θ_f N_f N_fᵀ`` of random stars: ``d`` unit normals within about
    ``spread`` radians of a random axis, angles summing to 2π."""
    axis = _unit(rng.standard_normal((k, 1, 3)))
    N = _unit(axis + spread * rng.standard_normal((k, d, 3)))
    th = rng.random((k, d)) + 0.2
    th *= 2 * np.pi / th.sum(1, keepdims=True)
    return np.einsum("kf,kfi,kfj->kij", th, N, N), N


def _check_eigenpairs(A, tol=20):
    """Jacobi's smallest eigenpair is an eigenpair of ``A`` to rounding and its eigenvalue is
    LAPACK's smallest."""
    X = K.smallest_eigenvectors3(np.ascontiguousarray(A))
    w = np.linalg.eigh(A)[0]
    scale = np.abs(w).max(axis=1)
    np.testing.assert_allclose(np.linalg.norm(X, axis=1), 1.0, atol=tol * EPS)
    lam = np.einsum("ki,kij,kj->k", X, A, X)
    assert np.all(np.abs(lam - w[:, 0]) <= tol * EPS * scale)
    res = np.einsum("kij,kj->ki", A, X) - lam[:, None] * X
    assert np.all(np.linalg.norm(res, axis=1) <= tol * EPS * scale)
    return X, w


@pytest.mark.parametrize("spread", [1.0, 0.3, 0.05, 1e-4])
def test_jacobi_matches_lapack_on_random_stars(spread):
    rng = np.random.default_rng(int(1e4 * spread) + 3)
    for d in (4, 6, 9):
        A, _ = _star_matrices(rng, 400, d, spread)
        X, w = _check_eigenpairs(A)
        # the eigenvectors agree up to sign as far as the gap allows (Davis–Kahan: both are
        # eigenvectors of A + O(eps |A|), so sin∠ ≲ eps |A| / gap)
        U = np.linalg.eigh(A)[1][:, :, 0]
        scale = np.abs(w).max(axis=1)
        sin = np.linalg.norm(np.cross(X, U), axis=1)
        assert np.all(sin <= 50 * EPS * scale / (w[:, 1] - w[:, 0]))
        if spread >= 0.05:  # most such stars have a well separated smallest eigenvalue
            assert np.mean(sin < 1e-12) > 0.9


def test_jacobi_on_flat_and_hinge_stars():
    rng = np.random.default_rng(7)
    k = 300
    # flat: every normal the same, A = 2π N Nᵀ (double zero eigenvalue): x is any unit vector ⊥ N
    N = _unit(rng.standard_normal((k, 3)))
    A = 2 * np.pi * N[:, :, None] * N[:, None, :]
    X, _ = _check_eigenpairs(A)
    assert np.abs((X * N).sum(1)).max() < 10 * EPS
    # flat up to rounding: normals differing in the last bits
    Nf = _unit(N[:, None, :] * (1 + 4 * EPS * rng.standard_normal((k, 6, 3))))
    A2 = (2 * np.pi / 6) * np.einsum("kfi,kfj->kij", Nf, Nf)
    X2, _ = _check_eigenpairs(A2)
    assert np.abs((X2 * N).sum(1)).max() < 1e-14
    # hinge: two normals, the eigenvector of the zero eigenvalue is the hinge line N1 × N2
    N1, N2 = _unit(rng.standard_normal((k, 3))), _unit(rng.standard_normal((k, 3)))
    A3 = np.pi * (N1[:, :, None] * N1[:, None, :] + N2[:, :, None] * N2[:, None, :])
    X3, _ = _check_eigenpairs(A3)
    line = _unit(np.cross(N1, N2))
    np.testing.assert_allclose(np.abs((X3 * line).sum(1)), 1.0, atol=1e-13)
    # already diagonal, a triple eigenvalue, the zero matrix, NaN
    special = np.array([np.diag([3.0, 1.0, 2.0]), 2.5 * np.eye(3), np.zeros((3, 3))])
    Xs = K.smallest_eigenvectors3(special)
    np.testing.assert_array_equal(np.abs(Xs[0]), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(Xs[1:], axis=1), 1.0)
    bad = np.eye(3)[None].copy()
    bad[0, 1, 2] = bad[0, 2, 1] = np.nan
    assert np.isnan(K.smallest_eigenvectors3(bad)).all()


def _flat_and_hinge_mesh():
    """A closed box-like mesh: a subdivided cube (flat face interiors, hinge edges, corners)."""
    import trimesh

    m = trimesh.creation.box()
    V, F = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    for _ in range(2):
        V, F = trimesh.remesh.subdivide(V, F)
    return np.asarray(V, float), np.asarray(F, np.int64)


def test_cov_on_flat_and_hinge_stars_matches_lapack_reference():
    V, F = _flat_and_hinge_mesh()
    topo = D.star_topology(F, len(V))
    E, G = D.cov(V, F, topo)
    Er, Gr = R.cov(V, F)
    assert topo.active.sum() > 50
    # flat and hinge stars have zero energy; the eight corners do not
    assert (E[topo.active] < 1e-28).sum() > 40 and (E > 0.1).sum() == 8
    scale = np.abs(Gr).max()
    np.testing.assert_allclose(E, Er, rtol=1e-12, atol=1e-14 * np.abs(Er).max())
    np.testing.assert_allclose(G, Gr, rtol=1e-12, atol=1e-13 * scale)


def test_ruling_directions_match_lapack_reference():
    import trimesh

    rng = np.random.default_rng(11)
    m = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(m.vertices) * [1.0, 1.0, 0.3] + 0.01 * rng.standard_normal((len(m.vertices), 3))
    F = np.asarray(m.faces, np.int64)
    Rn, Rr = D.ruling_directions(V, F), R.ruling_directions(V, F)
    np.testing.assert_allclose(np.linalg.norm(Rn, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.abs((Rn * Rr).sum(1)), 1.0, atol=1e-10)


def test_kernels_compile_in_memory_when_no_cache_directory_is_writable(monkeypatch):
    """numba raises at decoration time when it finds no writable cache location; the kernels then
    compile without the cache, with one warning per process."""
    import numba

    from pipeline.geometry.core import compiled as C

    def njit(**kw):
        if kw.get("cache"):
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x.py'")
        return numba.njit(**kw)

    monkeypatch.setattr(C, "njit", njit)
    monkeypatch.setattr(C, "_uncached", [])

    def f(x):
        return x / 0.0

    def g(x):
        return 2.0 * x

    with pytest.warns(RuntimeWarning, match="NUMBA_CACHE_DIR") as record:
        jf, jg = C.compiled(f), C.compiled(g)
    assert len(record) == 1
    assert jf(1.0) == np.inf and jg(3.0) == 6.0  # numpy's division semantics kept
