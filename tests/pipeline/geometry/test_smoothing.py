"""Smoothing, interpolation and the smoothing flow; boundary bias; convergence under refinement.

Convergence hierarchies use 4-1 subdivision of one base mesh (new vertices at edge midpoints,
then projected onto the smooth surface / boundary curve), not independently generated meshes:
the curved Hessian is known not to converge on irregular mesh sequences (§6.3.3).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from pipeline.errors import DegenerateMeshError
from pipeline.geometry import operators as ops
from pipeline.geometry.operators import smoothing as sm
from pipeline.geometry.core.topology import boundary_vertex_mask, nonmanifold_vertices

import gpytoolbox as gpy  # noqa: E402  (test dependencies: independent oracles)
import igl  # noqa: E402


# ---------------------------------------------------------------------------------------------
# meshes
# ---------------------------------------------------------------------------------------------


def planar_with_holes(N=30, jitter=0.25, seed=0):
    """Jittered grid on [0,1]² with two round holes (2-D coordinates, CCW, manifold)."""
    rng = np.random.default_rng(seed)
    g = np.arange(N + 1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    P = np.c_[X.ravel(), Y.ravel()].astype(float) / N
    inner = (X.ravel() > 0) & (X.ravel() < N) & (Y.ravel() > 0) & (Y.ravel() < N)
    P[inner] += rng.uniform(-jitter, jitter, (inner.sum(), 2)) / N
    i, j = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, b, c, d = i * (N + 1) + j, (i + 1) * (N + 1) + j, (i + 1) * (N + 1) + j + 1, i * (N + 1) + j + 1
    even = (i + j) % 2 == 0
    F = np.concatenate(
        [
            np.where(even[:, None], np.c_[a, b, c], np.c_[a, b, d]),
            np.where(even[:, None], np.c_[a, c, d], np.c_[b, c, d]),
        ]
    )
    cen = P[F].mean(axis=1)
    keep = (np.linalg.norm(cen - [0.3, 0.35], axis=1) > 0.13) & (
        np.linalg.norm(cen - [0.68, 0.62], axis=1) > 0.1
    )
    F = F[keep]
    while True:  # peel "ear" triangles (all three vertices on the boundary): spurious null vectors
        ear = boundary_vertex_mask(F, len(P))[F].all(axis=1)
        if not ear.any():
            break
        F = F[~ear]
    used, F = np.unique(F, return_inverse=True)
    F = F.reshape(-1, 3).astype(np.int64)
    P = P[used]
    assert len(nonmanifold_vertices(F, len(P))) == 0
    return P, F


def subdivide(V, F, project):
    """One 4-1 (midpoint) subdivision, then ``project(V, boundary_mask)`` onto the limit shape."""
    V2, F2 = igl.upsample(V, F)
    F2 = np.asarray(F2, dtype=np.int64)
    return project(np.asarray(V2, dtype=np.float64), boundary_vertex_mask(F2, len(V2))), F2


def hierarchy(V, F, project, levels):
    out = []
    for _ in range(levels):
        V, F = subdivide(V, F, project)
        out.append((V, F))
    return out


def disc_base(rings=2, sectors=6):
    """Triangulated unit disc: a centre vertex and ``rings`` rings of ``sectors * r`` vertices."""
    pts = [[0.0, 0.0]]
    ring_start = [0]
    for r in range(1, rings + 1):
        ring_start.append(len(pts))
        k = sectors * r
        t = 2 * np.pi * np.arange(k) / k
        pts += list(np.c_[r / rings * np.cos(t), r / rings * np.sin(t)])
    pts = np.array(pts)
    # Delaunay of this symmetric point set is a fine, fan-like triangulation of the disc
    from scipy.spatial import Delaunay

    F = Delaunay(pts).simplices.astype(np.int64)
    d = np.cross(
        np.c_[pts[F[:, 1]] - pts[F[:, 0]], np.zeros(len(F))],
        np.c_[pts[F[:, 2]] - pts[F[:, 0]], np.zeros(len(F))],
    )[:, 2]
    F[d < 0] = F[d < 0][:, [0, 2, 1]]
    return pts, F


def rates(errors):
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


def l2_error(V, F, u, exact):
    d = u - exact
    M = ops.mass_matrix(V, F, "full")
    return float(np.sqrt(d @ (M @ d)))


# ---------------------------------------------------------------------------------------------
# smoothing
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plane():
    return planar_with_holes()


def test_boundary_bias(plane):
    """Chapter 3: smoothing an affine function on a domain with holes — both Hessians return it
    unchanged (their null space holds the affine functions and their natural boundary conditions
    are as-linear-as-possible), the zero-Neumann Laplacian energy bends it at the boundary."""
    P, F = plane
    f = 2.0 * P[:, 0] - 3.0 * P[:, 1] + 0.5
    alpha = 1e4
    for energy in ("hessian", "curved_hessian"):
        u = sm.smooth(P, F, f, energy, alpha)
        assert np.abs(u - f).max() <= 1e-8 * np.abs(f).max(), energy
    u = sm.smooth(P, F, f, "laplacian", alpha)
    err = np.abs(u - f)
    bnd = boundary_vertex_mask(F, len(P))
    far = cKDTree(P[bnd]).query(P)[0] > 0.1  # at least 0.1 away from every boundary
    print(f"\nLaplacian-energy bias on an affine function (range {np.ptp(f):.1f}): error at the "
          f"boundary max {err[bnd].max():.3f} mean {err[bnd].mean():.3f}, far inside mean "
          f"{err[far].mean():.3f}")
    assert err[bnd].max() > 0.05 * np.ptp(f)
    assert err[bnd].mean() > 3 * err[far].mean()


def test_smooth_shapes_limits_and_factorization(plane):
    P, F = plane
    rng = np.random.default_rng(2)
    f = rng.normal(size=(len(P), 3))
    u = sm.smooth(P, F, f, "curved_hessian", 1e3)
    assert u.shape == f.shape
    u0 = sm.smooth(P, F, f[:, 0], "curved_hessian", 1e3)
    np.testing.assert_allclose(u0, u[:, 0], rtol=1e-10, atol=1e-12)
    # smoothing lowers the energy; α → ∞ returns the data
    Q = ops.curved_hessian_energy(P, F)
    assert u0 @ Q @ u0 < 1e-2 * (f[:, 0] @ Q @ f[:, 0])
    np.testing.assert_allclose(sm.smooth(P, F, f, "hessian", 1e14), f, atol=1e-5)
    # precomputed matrix, and the factorisation agrees with spsolve
    np.testing.assert_allclose(sm.smooth(P, F, f, Q, 1e3), u, rtol=1e-12, atol=1e-12)
    A = (Q + 1e3 * ops.mass_matrix(P, F)).tocsc()
    b = f[:, :2]
    np.testing.assert_allclose(sm.factorize(A)(b), spla.spsolve(A, b), rtol=1e-8, atol=1e-10)


def test_smooth_rejects_bad_arguments(plane):
    P, F = plane
    f = np.zeros(len(P))
    with pytest.raises(ValueError, match="alpha"):
        sm.smooth(P, F, f, "hessian", 0.0)
    with pytest.raises(ValueError, match="unknown energy"):
        sm.smooth(P, F, f, "bilaplace", 1.0)
    with pytest.raises(ValueError, match="shape"):
        sm.smooth(P, F, f[:-1], "hessian", 1.0)
    with pytest.raises(ValueError, match="NaN"):
        sm.smooth(P, F, np.full(len(P), np.nan), "hessian", 1.0)


# ---------------------------------------------------------------------------------------------
# interpolation
# ---------------------------------------------------------------------------------------------


def test_interpolate_affine_and_constraints(plane):
    P, F = plane
    f = 1.0 + P[:, 0] + 2.0 * P[:, 1]
    idx = np.array([0, len(P) // 2, len(P) - 1])
    for energy in ("hessian", "curved_hessian"):
        u = sm.interpolate(P, F, energy, idx, f[idx])
        np.testing.assert_allclose(u, f, atol=1e-9)
    u = sm.interpolate(P, F, "laplacian", idx, f[idx])
    np.testing.assert_allclose(u[idx], f[idx], rtol=0, atol=0)
    # vector values
    uv = sm.interpolate(P, F, "hessian", idx, np.c_[f[idx], 2 * f[idx]])
    np.testing.assert_allclose(uv[:, 1], 2 * uv[:, 0], rtol=1e-10)
    # two points cannot pin the Hessian's affine null space
    with pytest.raises(ValueError, match="unique minimiser"):
        sm.interpolate(P, F, "hessian", idx[:2], f[idx[:2]])
    with pytest.raises(ValueError, match="duplicates"):
        sm.interpolate(P, F, "hessian", [0, 0, 5], [1.0, 1.0, 2.0])


def test_biharmonic_convergence_on_spherical_cap(capsys):
    """Δ²u = f on a spherical cap of the unit sphere (polar angle ≤ θ0) with u = ∂u/∂n = 0 on
    the boundary, exact u = (z − cos θ0)², f = 36z² − 8 cos θ0 z − 12.  Mixed FEM (5.13): the
    zero-Neumann Laplacian energy with the boundary values fixed."""
    t0 = 1.0
    c0 = np.cos(t0)

    def project(V, bnd):
        V = V / np.linalg.norm(V, axis=1, keepdims=True)
        r = np.linalg.norm(V[bnd, :2], axis=1, keepdims=True)
        V[bnd, :2] *= np.sin(t0) / r
        V[bnd, 2] = c0
        return V

    P, F = disc_base(rings=2, sectors=6)
    r = np.linalg.norm(P, axis=1)
    phi = np.arctan2(P[:, 1], P[:, 0])
    th = r * t0
    V0 = np.c_[np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th)]
    errors, sizes = [], []
    for V, Fk in hierarchy(V0, F, project, 5):
        z = V[:, 2]
        exact = (z - c0) ** 2
        rhs = ops.mass_matrix(V, Fk) @ (36 * z**2 - 8 * c0 * z - 12)
        bnd = np.flatnonzero(boundary_vertex_mask(Fk, len(V)))
        u = sm.interpolate(V, Fk, "laplacian", bnd, np.zeros(len(bnd)), rhs=rhs)
        errors.append(l2_error(V, Fk, u, exact))
        sizes.append(len(Fk))
    rr = rates(errors)
    with capsys.disabled():  # shown in every run, not only with -s
        print(f"\nbiharmonic on a spherical cap: faces {sizes}\n  L2 errors "
              f"{' '.join(f'{x:.2e}' for x in errors)}\n  rates {np.array2string(rr, precision=2)}")
    assert rr[-1] >= 1.8


def test_curved_hessian_convergence_on_flat_annulus(capsys):
    """Minimise E_H on the annulus 0.4 ≤ r ≤ 1 with u = 1 inside, 0 outside; the natural
    condition u_νν = 0 completes the problem.  Exact: the radial biharmonic
    u = a + b r² + c ln r + d r² ln r with u(r1) = 1, u(r2) = 0, u_rr(r1) = u_rr(r2) = 0."""
    r1, r2 = 0.4, 1.0

    def urr_row(r):
        return [0.0, 2.0, -1.0 / r**2, 2.0 * np.log(r) + 3.0]

    def u_row(r):
        return [1.0, r**2, np.log(r), r**2 * np.log(r)]

    coef = np.linalg.solve(np.array([u_row(r1), u_row(r2), urr_row(r1), urr_row(r2)]), [1, 0, 0, 0])

    def exact(V):
        r = np.linalg.norm(V, axis=1)
        return coef @ np.array([np.ones_like(r), r**2, np.log(r), r**2 * np.log(r)])

    def project(V, bnd):
        r = np.linalg.norm(V[bnd], axis=1)
        target = np.where(r < 0.5 * (r1 + r2), r1, r2)
        V[bnd] *= (target / r)[:, None]
        return V

    sectors, rings = 12, 2
    t = 2 * np.pi * np.arange(sectors) / sectors
    rad = np.linspace(r1, r2, rings + 1)
    P = np.concatenate([np.c_[q * np.cos(t), q * np.sin(t)] for q in rad])
    F = []
    for k in range(rings):
        for s in range(sectors):
            a, b = k * sectors + s, k * sectors + (s + 1) % sectors
            c, d = a + sectors, b + sectors
            F += [[a, b, d], [a, d, c]] if (k + s) % 2 else [[a, b, c], [b, d, c]]
    F = np.array(F, dtype=np.int64)
    errors, sizes = [], []
    for V, Fk in hierarchy(P, F, project, 5):
        bnd = np.flatnonzero(boundary_vertex_mask(Fk, len(V)))
        vals = (np.linalg.norm(V[bnd], axis=1) < 0.5 * (r1 + r2)).astype(float)
        u = sm.interpolate(V, Fk, "curved_hessian", bnd, vals)
        errors.append(l2_error(V, Fk, u, exact(V)))
        sizes.append(len(Fk))
    rr = rates(errors)
    with capsys.disabled():
        print(f"\ncurved Hessian on a flat annulus: faces {sizes}\n  L2 errors "
              f"{' '.join(f'{x:.2e}' for x in errors)}\n  rates {np.array2string(rr, precision=2)}")
    assert rr[-1] >= 0.8


# ---------------------------------------------------------------------------------------------
# smoothing flow
# ---------------------------------------------------------------------------------------------


def test_smooth_surface_denoises_sphere_and_is_scale_free():
    V, F = gpy.icosphere(4)
    F = F.astype(np.int64)
    rng = np.random.default_rng(5)
    h = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    N = V + rng.normal(0, 0.1 * h, V.shape)

    def roughness(X):  # deviation of the radius from its mean, relative to h
        r = np.linalg.norm(X, axis=1)
        return np.std(r) / h

    for energy in ("curved_hessian", "hessian", "laplacian"):
        X = sm.smooth_surface(N, F, energy, alpha=0.1, iterations=2)
        assert roughness(X) < 0.3 * roughness(N), energy
        # the same alpha on a scaled copy gives the scaled result
        Xs = sm.smooth_surface(1000.0 * N, F, energy, alpha=0.1, iterations=2)
        np.testing.assert_allclose(Xs, 1000.0 * X, rtol=1e-7, atol=1e-7)
    np.testing.assert_array_equal(sm.smooth_surface(N, F, iterations=0), N)


def test_smooth_surface_open_mesh_and_errors():
    P, F = planar_with_holes(N=16)
    V = np.c_[P, 0.02 * np.sin(7 * P[:, 0])]
    X = sm.smooth_surface(V, F, "curved_hessian", alpha=1.0, iterations=1)
    assert X.shape == V.shape and np.all(np.isfinite(X))
    with pytest.raises(ValueError, match="energy"):
        sm.smooth_surface(V, F, "laplacian_dirichlet", 1.0, 1)
    with pytest.raises(ValueError, match="iterations"):
        sm.smooth_surface(V, F, "hessian", 1.0, -1)
    Vd = V.copy()
    Vd[F[0, 2]] = 0.5 * (Vd[F[0, 0]] + Vd[F[0, 1]])
    with pytest.raises(DegenerateMeshError):
        sm.smooth_surface(Vd, F, "hessian", 1.0, 1)
