"""Developability energies (thesis §7.2, appendix C): golden values, gradients, invariances."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.geometry.developable import energies as D
from pipeline.geometry.core import quantities as Q
from pipeline.geometry.core.topology import boundary_vertex_mask
from tests.meshdata import read_obj_geometry, trimesh_arrays

SPOT = Path(__file__).resolve().parents[3] / "pipeline" / "data" / "spot.obj"
NAMES = list(D.ENERGIES)
COV_NAMES = ["cov", "cov_max", "cov_enhanced", "cov_enhanced_max"]

GOLDEN = {
    "icosahedron": dict(
        cov=11.577531, cov_max=1.7994412, cov_enhanced=13.369712,
        cov_enhanced_max=16.712396, comb=4.2917961, comb_max=8.0,
    ),
    "icosphere2": dict(
        cov=14.116839, cov_max=1.7088301, cov_enhanced=14.304434,
        cov_enhanced_max=13.812967, comb=3.7543753, comb_max=6.913469,
    ),
}


# ---------------------------------------------------------------------------------------------
# meshes
# ---------------------------------------------------------------------------------------------


def _flip_random_edges(V, F, rng, count):
    """Flip ``count`` random interior edges (keeping valences ≥ 3 and the mesh simple) so that
    the mesh has valences other than 5 and 6."""
    F = F.copy()
    done = 0
    for _ in range(20 * count):
        if done == count:
            break
        f1 = int(rng.integers(len(F)))
        i = int(rng.integers(3))
        a, b, c = F[f1, i], F[f1, (i + 1) % 3], F[f1, (i + 2) % 3]
        # face holding the half-edge b -> a
        hit = np.flatnonzero(
            ((F[:, 0] == b) & (F[:, 1] == a))
            | ((F[:, 1] == b) & (F[:, 2] == a))
            | ((F[:, 2] == b) & (F[:, 0] == a))
        )
        if len(hit) != 1:
            continue
        f2 = int(hit[0])
        d = int(np.setdiff1d(F[f2], [a, b])[0])
        uniq = trimesh.Trimesh(V, F, process=False).edges_unique
        val = np.bincount(uniq.ravel(), minlength=len(V))
        edges = {tuple(e) for e in np.sort(uniq, axis=1).tolist()}
        if (min(c, d), max(c, d)) in edges or val[a] <= 4 or val[b] <= 4:
            continue
        F[f1] = (c, a, d)
        F[f2] = (d, b, c)
        done += 1
    return F


@pytest.fixture(scope="module")
def spot():
    return read_obj_geometry(SPOT)


@pytest.fixture(scope="module")
def irregular_sphere():
    """Perturbed icosphere(2) with random edge flips (valences 4–8) and a hole (boundary)."""
    rng = np.random.default_rng(7)
    V, F = trimesh_arrays(trimesh.creation.icosphere(subdivisions=2))
    F = _flip_random_edges(V, F, rng, 25)
    F = F[3:]  # open a small hole: boundary vertices must carry no energy but still move
    V = V + 0.04 * rng.standard_normal(V.shape)
    return V, F


@pytest.fixture(scope="module")
def perturbed_spot(spot):
    V, F = spot
    rng = np.random.default_rng(3)
    h = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    return V + 0.1 * h * rng.standard_normal(V.shape), F


def _valences(F, n):
    uniq = trimesh.Trimesh(np.zeros((n, 3)), F, process=False).edges_unique
    return np.bincount(uniq.ravel(), minlength=n)


# ---------------------------------------------------------------------------------------------
# golden values and conventions
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mesh_name", list(GOLDEN))
@pytest.mark.parametrize("name", NAMES)
def test_golden_values(mesh_name, name):
    if mesh_name == "icosahedron":
        V, F = trimesh_arrays(trimesh.creation.icosahedron())
    else:
        V, F = trimesh_arrays(trimesh.creation.icosphere(subdivisions=2))
    E, G = D.ENERGIES[name](V, F)
    assert E.shape == (len(V),) and G.shape == (len(V), 3)
    assert E.sum() == pytest.approx(GOLDEN[mesh_name][name], rel=1e-6)
    assert np.all(E >= -1e-15)


def test_geometry_matches_quantities(spot):
    V, F = spot
    geo = D._Geometry(V, F)
    np.testing.assert_allclose(geo.theta, Q.corner_angles(V, F), rtol=0, atol=1e-13)
    np.testing.assert_allclose(geo.N, Q.face_normals(V, F), rtol=0, atol=1e-13)
    np.testing.assert_allclose(geo.dbl / 2, Q.face_areas(V, F), rtol=1e-13)


def test_topology_tables_and_activity(irregular_sphere):
    V, F = irregular_sphere
    topo = D.star_topology(F, len(V))
    val = _valences(F, len(V))
    bnd = boundary_vertex_mask(F, len(V))
    assert bnd.any()
    np.testing.assert_array_equal(topo.active, ~bnd & (val >= 4))
    for g in topo.groups:
        d = g.valence
        assert g.arc.shape == (d * (d - 3) // 2, d)  # n(n−3)/2 contiguous bipartitions
        assert np.all(g.arc.sum(1) >= 2) and np.all((~g.arc).sum(1) >= 2)
        assert len(g.tri) == 4 * (d * (d - 1) * (d - 2) // 6)
        # consecutive star faces share an edge with the centre vertex
        for row, v in zip(g.faces[:5], g.vertices[:5]):
            for s in range(d):
                shared = set(F[row[s]]) & set(F[row[(s + 1) % d]])
                assert v in shared and len(shared) == 2
    assert {g.valence for g in topo.groups} >= {4, 5, 6, 7}


def test_inactive_vertices_have_zero_energy(irregular_sphere):
    V, F = irregular_sphere
    topo = D.star_topology(F, len(V))
    for name in NAMES:
        E, G = D.ENERGIES[name](V, F, topo)
        assert np.all(E[~topo.active] == 0.0)
        assert np.all(np.isfinite(G))
        # boundary vertices still move (they belong to stars of active neighbours)
        assert np.abs(G[~topo.active]).sum() > 0


def test_topology_reuse_and_errors(irregular_sphere):
    V, F = irregular_sphere
    topo = D.star_topology(F, len(V))
    for name in NAMES:
        E1, G1 = D.ENERGIES[name](V, F)
        E2, G2 = D.energy(name, V, F, topo)
        np.testing.assert_array_equal(E1, E2)
        np.testing.assert_array_equal(G1, G2)
    with pytest.raises(ValueError, match="rebuild"):
        D.cov(V, F[:-1], topo)
    with pytest.raises(ValueError, match="unknown developability energy"):
        D.energy("nope", V, F)


# ---------------------------------------------------------------------------------------------
# gradients
# ---------------------------------------------------------------------------------------------


def _fd_gradient(fn, V, F, topo, verts, h=1e-6):
    fd = np.zeros((len(verts), 3))
    for r, i in enumerate(verts):
        for k in range(3):
            Vp = V.copy()
            Vp[i, k] += h
            Vm = V.copy()
            Vm[i, k] -= h
            fd[r, k] = (fn(Vp, F, topo)[0].sum() - fn(Vm, F, topo)[0].sum()) / (2 * h)
    return fd


@pytest.mark.parametrize("name", NAMES)
def test_gradient_full_fd_irregular_sphere(name, irregular_sphere):
    """Central differences in every coordinate of a randomly perturbed irregular mesh."""
    V, F = irregular_sphere
    topo = D.star_topology(F, len(V))
    fn = D.ENERGIES[name]
    _, G = fn(V, F, topo)
    fd = _fd_gradient(fn, V, F, topo, np.arange(len(V)))
    assert np.linalg.norm(fd - G) / np.linalg.norm(G) <= 1e-6


@pytest.mark.parametrize("name", NAMES)
def test_gradient_fd_spot(name, perturbed_spot):
    """Central differences at random vertices of the perturbed spot (valences 4–8)."""
    V, F = perturbed_spot
    topo = D.star_topology(F, len(V))
    fn = D.ENERGIES[name]
    _, G = fn(V, F, topo)
    verts = np.random.default_rng(11).choice(len(V), 12, replace=False)
    fd = _fd_gradient(fn, V, F, topo, verts)
    assert np.linalg.norm(fd - G[verts]) / np.linalg.norm(G[verts]) <= 1e-6


@pytest.mark.parametrize("name", NAMES)
def test_gradient_fd_nearly_flat(name):
    """Nearly flat stars (normals within ~1e-4 rad: small-angle branch of the log map, centres of
    nearly coincident normals) still have exact gradients."""
    rng = np.random.default_rng(4)
    k = 7
    x, y = np.meshgrid(np.linspace(0, 1, k), np.linspace(0, 1, k))
    x = x + 0.03 * rng.standard_normal(x.shape)
    y = y + 0.03 * rng.standard_normal(y.shape)
    z = 2e-5 * rng.standard_normal(x.shape)
    V = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    idx = np.arange(k * k).reshape(k, k)
    q = np.stack(
        [idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()], 1
    )
    F = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    topo = D.star_topology(F, len(V))
    fn = D.ENERGIES[name]
    E, G = fn(V, F, topo)
    assert 0 < E.sum() < 1e-4
    # the geometry varies on the scale of the 2e-5 noise, so the step must be far below it
    fd = _fd_gradient(fn, V, F, topo, np.arange(len(V)), h=1e-9)
    assert np.linalg.norm(fd - G) / np.linalg.norm(G) <= 1e-6


# ---------------------------------------------------------------------------------------------
# invariances
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_rigid_motion_and_scale_invariance(name, irregular_sphere):
    V, F = irregular_sphere
    rng = np.random.default_rng(5)
    R, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    if np.linalg.det(R) < 0:
        R[:, 0] *= -1
    s = 3.7
    V2 = s * V @ R.T + np.array([1.5, -2.0, 0.25])
    E1, G1 = D.ENERGIES[name](V, F)
    E2, G2 = D.ENERGIES[name](V2, F)
    np.testing.assert_allclose(E2, E1, rtol=1e-9, atol=1e-12)
    # the gradient rotates with the mesh and scales with 1/s
    np.testing.assert_allclose(G2, (G1 @ R.T) / s, rtol=1e-7, atol=1e-9 * np.abs(G1).max())


def _midpoint_subdivide(V, F):
    """4-1 midpoint subdivision; the original vertices keep their indices."""
    n = len(V)
    E = np.sort(np.concatenate([F[:, [1, 2]], F[:, [2, 0]], F[:, [0, 1]]]), axis=1)
    uE, inv = np.unique(E, axis=0, return_inverse=True)
    inv = inv.ravel()
    m = len(F)
    mid = n + inv.reshape(3, m).T  # mid[f, i]: midpoint of the edge opposite corner i
    V2 = np.concatenate([V, 0.5 * (V[uE[:, 0]] + V[uE[:, 1]])])
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    ma, mb, mc = mid[:, 0], mid[:, 1], mid[:, 2]
    F2 = np.concatenate(
        [np.stack(t, axis=1) for t in ((a, mc, mb), (b, ma, mc), (c, mb, ma), (ma, mb, mc))]
    )
    return V2, F2


@pytest.mark.parametrize("name", NAMES)
def test_midpoint_subdivision_leaves_energy_unchanged(name, irregular_sphere):
    V, F = irregular_sphere
    V2, F2 = _midpoint_subdivide(V, F)
    E1, _ = D.ENERGIES[name](V, F)
    E2, _ = D.ENERGIES[name](V2, F2)
    n = len(V)
    np.testing.assert_allclose(E2[:n], E1, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(E2[n:], 0.0, atol=1e-12)  # new vertices are flat or hinges
    assert E2.sum() == pytest.approx(E1.sum(), rel=1e-9)


def _split_face(V, F, f, w):
    """1-3 split of face ``f`` at the point with barycentric weights ``w`` (new flat vertex of
    valence 3)."""
    a, b, c = F[f]
    p = len(V)
    V2 = np.concatenate([V, (np.asarray(w)[:, None] * V[[a, b, c]]).sum(0, keepdims=True)])
    F2 = np.concatenate([np.delete(F, f, axis=0), [[a, b, p], [b, c, p], [c, a, p]]])
    return V2, F2


def _split_edge(V, F, f, i):
    """Split the edge opposite corner ``i`` of face ``f`` at its midpoint (new flat/hinge
    vertex of valence 4; the two incident faces are each cut in two)."""
    c, a, b = F[f, i], F[f, (i + 1) % 3], F[f, (i + 2) % 3]
    hit = np.flatnonzero(
        ((F[:, 0] == b) & (F[:, 1] == a))
        | ((F[:, 1] == b) & (F[:, 2] == a))
        | ((F[:, 2] == b) & (F[:, 0] == a))
    )
    g = int(hit[0])
    d = int(np.setdiff1d(F[g], [a, b])[0])
    p = len(V)
    V2 = np.concatenate([V, 0.5 * (V[[a]] + V[[b]])])
    keep = np.delete(F, [f, g], axis=0)
    F2 = np.concatenate([keep, [[c, a, p], [c, p, b], [d, b, p], [d, p, a]]])
    return V2, F2


@pytest.mark.parametrize("name", ["cov", "cov_max"])
def test_covariance_unchanged_by_flat_vertex(name, irregular_sphere):
    """A vertex inserted inside a face (1-3 split, new valence 3) or on an edge midpoint (new
    valence-4 hinge) changes no cov / cov_max value: around every old vertex the normals are the
    same and the angles are only subdivided (7.5)."""
    V, F = irregular_sphere
    n = len(V)
    E1, _ = D.ENERGIES[name](V, F)
    cases = [_split_face(V, F, 40, (1 / 3, 1 / 3, 1 / 3)), _split_face(V, F, 77, (0.6, 0.3, 0.1))]
    cases.append(_split_edge(V, F, 60, 1))
    for V2, F2 in cases:
        E2, G2 = D.ENERGIES[name](V2, F2)
        np.testing.assert_allclose(E2[:n], E1, rtol=1e-9, atol=1e-12)
        assert abs(E2[n]) <= 1e-12
        assert np.all(np.isfinite(G2))
    assert D.star_topology(cases[-1][1], n + 1).active[n]  # the hinge vertex is scored


def _partly_flat_grid():
    """Grid over [-1,1]² with z = 0 for x < 0.2 (planar; in-plane noise) and a doubly curved,
    noisy bump for x > 0.2."""
    rng = np.random.default_rng(2)
    k = 13
    x, y = np.meshgrid(np.linspace(-1, 1, k), np.linspace(-1, 1, k))
    x = x + 0.02 * rng.standard_normal(x.shape)
    y = y + 0.02 * rng.standard_normal(y.shape)
    bump = np.clip(x - 0.2, 0, None)
    z = 0.8 * bump**2 * (1 + 0.5 * y**2) + 0.01 * bump * rng.standard_normal(x.shape)
    V = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    idx = np.arange(k * k).reshape(k, k)
    q = np.stack(
        [idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()], 1
    )
    return V, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


@pytest.mark.parametrize("name", COV_NAMES)
def test_covariance_energies_unchanged_by_vertex_in_flat_region(name):
    """A flat vertex added inside a planar region (face split and edge split) leaves every
    covariance energy unchanged, including the enhanced ones, and itself scores zero.

    Adding a flat vertex next to a *curved* vertex does change the enhanced energies of that
    vertex: with the area-weighted vertex normal of §7.2.3 (the convention of the golden values)
    the split re-weights the faces of its star — see
    ``test_enhanced_flat_vertex_next_to_curved_vertex``."""
    V, F = _partly_flat_grid()
    n = len(V)
    E1, _ = D.ENERGIES[name](V, F)
    assert E1.max() > 1e-4  # the bump is not developable
    cen = V[F].mean(1)
    f = int(np.argmin(np.linalg.norm(cen[:, :2] - [-0.5, 0.0], axis=1)))
    for V2, F2 in (_split_face(V, F, f, (0.5, 0.3, 0.2)), _split_edge(V, F, f, 0)):
        E2, G2 = D.ENERGIES[name](V2, F2)
        np.testing.assert_allclose(E2[:n], E1, rtol=1e-9, atol=1e-12)
        assert abs(E2[n]) <= 1e-12
        assert np.all(np.isfinite(G2))


ENHANCED = ["cov_enhanced", "cov_enhanced_max"]


@pytest.mark.parametrize("name", ENHANCED)
def test_enhanced_flat_vertex_next_to_curved_vertex(name, irregular_sphere):
    """The issue asks the enhanced energies to be unchanged by adding a flat vertex, and to
    reproduce its golden values; both cannot hold.

    A flat vertex inserted into a face (1-3 split) or an edge of a *curved* star leaves its
    normals and (summed) angles alone but not its face areas: the split face keeps only part of
    its area in the star. With the area-weighted vertex normal of §7.2.3 (with which the golden
    values were made) ``N_i`` and the log map move, and the energies of the split face's
    vertices change (here by up to a few per cent of those vertices' energy). With the
    angle-weighted normal (``vertex_normal="angle"``) they are unchanged to rounding, but the
    icosphere(2) golden values are off by 0.32 % (cov_enhanced) and 0.014 % (cov_enhanced_max).
    The default stays area-weighted (golden values); the angle variant is the invariant one."""
    V, F = irregular_sphere
    n = len(V)
    fn = D.ENERGIES[name]
    cases = [_split_face(V, F, 40, (1 / 3, 1 / 3, 1 / 3)), _split_face(V, F, 77, (0.6, 0.3, 0.1)),
             _split_edge(V, F, 60, 1)]
    E1, E1a = fn(V, F)[0], fn(V, F, vertex_normal="angle")[0]
    assert E1.max() > 1e-2  # curved stars
    worst = 0.0
    for V2, F2 in cases:
        E2 = fn(V2, F2)[0]
        worst = max(worst, float(np.max(np.abs(E2[:n] - E1) / np.maximum(E1, 1e-12))))
        E2a, G2a = fn(V2, F2, vertex_normal="angle")
        np.testing.assert_allclose(E2a[:n], E1a, rtol=1e-9, atol=1e-12)
        assert abs(E2a[n]) <= 1e-12 and np.all(np.isfinite(G2a))
    assert worst > 1e-3  # the area-weighted normal is not tessellation-invariant
    # and the angle-weighted normal does not reproduce the golden values on icosphere(2)
    Vi, Fi = trimesh_arrays(trimesh.creation.icosphere(subdivisions=2))
    area, angle = fn(Vi, Fi)[0].sum(), fn(Vi, Fi, vertex_normal="angle")[0].sum()
    assert area == pytest.approx(GOLDEN["icosphere2"][name], rel=1e-6)
    assert abs(angle / GOLDEN["icosphere2"][name] - 1) > 1e-4
    Vc, Fc = trimesh_arrays(trimesh.creation.icosahedron())  # symmetric: both agree
    assert fn(Vc, Fc, vertex_normal="angle")[0].sum() == pytest.approx(GOLDEN["icosahedron"][name], rel=1e-6)


@pytest.mark.parametrize("name", ENHANCED)
def test_gradient_angle_weighted_normal(name, irregular_sphere):
    V, F = irregular_sphere
    topo = D.star_topology(F, len(V))

    def fn(X, F, t):
        return D.ENERGIES[name](X, F, t, vertex_normal="angle")

    E, G = fn(V, F, topo)
    assert not np.allclose(E, D.ENERGIES[name](V, F, topo)[0])
    fd = _fd_gradient(fn, V, F, topo, np.arange(len(V)))
    assert np.linalg.norm(fd - G) / np.linalg.norm(G) <= 1e-6
    with pytest.raises(ValueError, match="vertex_normal"):
        D.ENERGIES[name](V, F, topo, vertex_normal="uniform")


def test_flat_and_hinge_stars_have_zero_energy():
    # a folded grid: two planes meeting along a straight line; interior vertices are flat or hinges
    x, y = np.meshgrid(np.linspace(-1, 1, 9), np.linspace(-1, 1, 9))
    z = 0.6 * np.abs(x)
    V = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    idx = np.arange(81).reshape(9, 9)
    q = np.stack(
        [idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()], 1
    )
    F = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    topo = D.star_topology(F, len(V))
    assert topo.active.sum() == 49
    for name in NAMES:
        E, G = D.ENERGIES[name](V, F, topo)
        assert np.abs(E).max() <= 1e-12, name
    R = D.ruling_directions(V, F)
    # on the fold line the ruling is the fold axis y (on the flat parts it is not unique)
    fold = topo.active & (np.abs(V[:, 0]) < 1e-12)
    np.testing.assert_allclose(np.abs(R[fold, 1]), 1.0, atol=1e-12)


def test_ruling_directions_on_a_cylinder():
    # open cylinder around the z axis: every interior normal is horizontal, rulings are vertical
    k, rings = 24, 8
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    z = np.linspace(0, 2, rings)
    V = np.stack(
        [np.tile(np.cos(t), rings), np.tile(np.sin(t), rings), np.repeat(z, k)], axis=1
    )
    F = []
    for r in range(rings - 1):
        for i in range(k):
            a, b = r * k + i, r * k + (i + 1) % k
            c, d = a + k, b + k
            F += [(a, b, d), (a, d, c)]
    F = np.asarray(F, dtype=np.int64)
    R = D.ruling_directions(V, F)
    np.testing.assert_allclose(np.linalg.norm(R, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(R[:, 2]), 1.0, atol=1e-10)
    for name in NAMES:
        E, _ = D.ENERGIES[name](V, F)
        assert np.abs(E).max() <= 1e-12, name


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_zero_area_face_gives_nan_not_garbage():
    V, F = trimesh_arrays(trimesh.creation.icosphere(subdivisions=1))
    V = V.copy()
    a, _, c = F[0]
    V[c] = V[a]  # face 0 collapses to a segment: its normal is undefined
    for name in NAMES:
        E, _ = D.ENERGIES[name](V, F)
        assert np.isnan(E[F[0]]).any(), name
        assert np.isfinite(E[np.setdiff1d(np.arange(len(V)), np.unique(F[(F == a).any(1)]))]).all()
    assert np.isnan(D.ruling_directions(V, F)[a]).all()
