"""The hinge condition (Definition 7.2, Theorem 7.1): star-plane residuals and their Jacobian, the
hinge-DAF metric on exact hinges, a crumpled flat star and an irregular triangulation, and the hinge
finish restoring hinges on a perturbed developable."""

import types

import numpy as np

import tests.ruled_meshes as rm
from pipeline.geometry.core.quantities import angle_defect, vertex_normal_moments
from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.developable.defect import interior_vertex_mask
from pipeline.geometry.developable.hinge import (HINGE_LAMBDA, developable_region, developable_surface_region,
                                                 hinge_daf, hinge_mask, ring_planes, star_plane_residuals,
                                                 star_planes)
from pipeline.geometry.developable.defect import DefectJacobian, defect_jacobian
from pipeline.geometry.developable.hinge_finish import flat_seams, hinge_finish, normal_equations, stuck_peaks
from tests.meshdata import perturbed_sphere


def test_residuals_square_to_lambda_and_their_jacobian_matches_finite_differences():
    V, F = perturbed_sphere(seed=3)
    active = interior_vertex_mask(F, len(V))
    res = star_plane_residuals(V, F, active)
    lam, U = star_planes(V, F)
    per_vertex = np.bincount(F.ravel()[active[F].ravel()], weights=res.w * res.r ** 2, minlength=len(V))
    assert np.allclose(per_vertex[active], lam[active], rtol=1e-10, atol=1e-15)
    assert np.allclose(np.linalg.eigvalsh(vertex_normal_moments(V, F))[:, 0], lam, atol=1e-15)
    # u held fixed: r(x) = u . N_f(x) is smooth; compare J with central differences
    rng = np.random.default_rng(0)
    d = rng.standard_normal(V.shape)
    eps = 1e-6
    rows_u = np.repeat(U[None], 1, 0)[0]

    def r_fixed(X):
        a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
        N = np.cross(b - a, c - a)
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        corner = np.flatnonzero(active[F].ravel())
        return np.einsum("ij,ij->i", rows_u[F.ravel()[corner]], N[corner // 3])

    fd = (r_fixed(V + eps * d) - r_fixed(V - eps * d)) / (2 * eps)
    assert np.allclose(res.J @ d.ravel(), fd, rtol=1e-5, atol=1e-8)


def test_exact_hinges_and_flat_sheets_have_hinge_daf_one():
    for V, F in (rm.folded_sheet(rows=6, cols_per_panel=4), rm.cylinder(k=24, rows=5, closed=False),
                 rm.cone(k=24, rows=5, closed=False)):
        assert hinge_daf(V, F) > 0.999


def test_a_crumpled_flat_star_is_flat_but_not_a_hinge():
    """A zig-zag star whose angle sum is 2π (Figure 7.2: flattenable, not developable)."""
    k = 8
    t = np.arange(k) * 2 * np.pi / k
    z = 0.25 * (-1) ** np.arange(k)
    ring = np.stack([np.cos(t), np.sin(t), z], axis=1)
    F = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    # lift the centre until its angle sum is 2π: the star is then flattenable
    lo, hi = -1.0, 1.0
    for _ in range(80):
        c = 0.5 * (lo + hi)
        V = np.vstack([[0, 0, c], ring])
        K = angle_defect(V, F, boundary_mask=np.r_[False, np.ones(k, bool)])[0]
        lo, hi = (c, hi) if K > 0 else (lo, c)
    assert abs(K) < 1e-9
    lam, _ = star_planes(V, F)
    assert lam[0] > 100 * HINGE_LAMBDA
    assert not hinge_mask(V, F)[0] and abs(angle_defect(V, F, boundary_mask=np.r_[False, np.ones(k, bool)])[0]) < 1e-3


def test_an_irregular_triangulation_of_a_cylinder_is_developable_but_rarely_hinged():
    """Hinges need edges along the rulings (Lemma 7.1): an exact cylinder triangulated irregularly
    is flat everywhere but most of its stars are not hinges, far more at 1k faces than at 20k."""
    coarse, fine = rm.random_cylinder(40, 16), rm.random_cylinder(160, 64)
    assert hinge_daf(*coarse) < 0.2 < 0.7 < hinge_daf(*fine)


def _flat_grid(n):
    """A flat n × n vertex grid on the unit square, two triangles a cell."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    V = np.stack([u.ravel(), v.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    return V, np.concatenate([np.stack([a, a + n, a + n + 1], 1), np.stack([a, a + n + 1, a + 1], 1)])


def test_the_developable_region_of_a_box_is_all_but_its_corners_and_their_neighbours():
    """A box's faces and edges are flat hinges; its corners are cones (K = π/2). The region is
    every vertex two or more edges from a corner; a perturbed sphere has none."""
    import trimesh
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.6))
    V, F = box.vertices, box.faces
    for _ in range(3):
        V, F = trimesh.remesh.subdivide(V, F)
    region = developable_region(V, F)
    corner = np.abs(np.abs(angle_defect(V, F)) - np.pi / 2) < 1e-9
    assert corner.sum() == 8
    E = unique_edges(F)[0]
    near = corner.copy()
    near[E[corner[E[:, 0]], 1]] = near[E[corner[E[:, 1]], 0]] = True
    assert not region[near].any() and region[~near].all()
    assert not developable_region(*perturbed_sphere(seed=3)).any()


def test_a_developable_region_needs_three_rings_of_vertices():
    """A flat square's boundary vertices are not interior, so one ring more is peeled: 8 × 8
    vertices leave 4 × 4 = 16 inside, fewer than a three-ring disk (37), so no region; 12 × 12
    leave 8 × 8 = 64, all kept."""
    assert not developable_region(*_flat_grid(8)).any()
    assert developable_region(*_flat_grid(12)).sum() == 64
    assert developable_region(*_flat_grid(8), min_vertices=16).sum() == 16


def test_an_irregular_cylinder_is_a_developable_surface_region_but_not_a_hinged_one():
    """Two rings of an irregularly triangulated cylinder have their normals near one great circle
    (ring_planes), though its stars are rarely hinges; a sphere has no such region. One ring is the
    star."""
    V, F = rm.random_cylinder(80, 32)
    assert developable_surface_region(V, F).mean() > 0.99
    assert not developable_region(V, F).any()
    assert not developable_surface_region(*perturbed_sphere(seed=3)).any()
    lam1, u1 = ring_planes(V, F, 1)
    lam, u = star_planes(V, F)
    assert np.allclose(lam1, lam, rtol=0, atol=1e-14) and np.allclose(np.abs((u1 * u).sum(axis=1)), 1.0)
    lam2, u2 = ring_planes(V, F, 2)
    assert np.mean(lam2 < 1e-3) > 0.99 and np.median(np.abs(u2[:, 2])) > 0.99     # the pole: the axis


def test_the_hinge_finish_restores_hinges_on_a_perturbed_developable():
    V, F = rm.cylinder(k=36, rows=8, closed=False)
    rng = np.random.default_rng(1)
    interior = interior_vertex_mask(F, len(V))
    Vp = V + 0.01 * rng.standard_normal(V.shape) * interior[:, None]
    before = hinge_daf(Vp, F)
    settings = types.SimpleNamespace(hinge_iterations=40, hinge_defect_weight=30.0, hinge_cg_iterations=100,
                                     fidelity=0.0, min_angle_deg=3.0, hinge_flat_seam_cutoff=0.0,
                                     hinge_release_iterations=0)
    X, F2, _, _, stats = hinge_finish(Vp, F, np.zeros(len(V), bool), settings)
    assert before < 0.1 and hinge_daf(X, F2) > 0.9 and stats["hinge_steps"] > 0
    assert stats["hinge_merit_end"] < 1e-3 * stats["hinge_merit_start"]


def test_the_finish_applies_the_gauss_newton_normal_matrix_it_does_not_form():
    """``normal_equations``' operator is JᵀWJ + ρ J_KᵀJ_K (assembled here from the residuals and the
    defect Jacobian), symmetric, with the diagonal it reports, and g = JᵀWr + ρ J_KᵀK."""
    V, F = perturbed_sphere(seed=3, subdivisions=1)
    active = np.ones(len(V), bool)
    active[::5] = False
    rho = 30.0
    apply, diagonal, g = normal_equations(V, F, active, rho, 0.0, None, DefectJacobian(F, len(V)))
    res = star_plane_residuals(V, F, active)
    K, JK = defect_jacobian(V, F)
    J, Jk = res.J.toarray(), JK.toarray()[active]
    H = J.T @ (res.w[:, None] * J) + rho * Jk.T @ Jk
    applied = np.column_stack([apply(e) for e in np.eye(3 * len(V))])
    assert np.allclose(applied, H, rtol=1e-12, atol=1e-12 * np.abs(H).max())
    assert np.allclose(applied, applied.T, atol=1e-12 * np.abs(H).max())
    assert np.allclose(diagonal, np.diag(H), rtol=1e-12)
    assert np.allclose(g, J.T @ (res.w * res.r) + rho * Jk.T @ K[active], rtol=1e-12, atol=1e-15)




def test_flat_seams_take_the_defect_rows_and_no_hinge_rows():
    """With flat seam vertices the operator is JᵀWJ + ρ J_KᵀJ_K with J_K over the active vertices and
    the flat seams, J (the star-plane rows) over the active ones only; g likewise."""
    V, F = perturbed_sphere(seed=5, subdivisions=1)
    n, rho = len(V), 30.0
    seam = np.zeros(n, bool)
    seam[::4] = True
    K = angle_defect(V, F)
    cutoff = float(np.median(np.abs(K[seam])))
    flat = flat_seams(V, F, seam, cutoff)
    assert flat_seams(V, F, seam, 0.0) is None
    assert np.array_equal(flat, seam & (np.abs(K) < cutoff)) and 0 < flat.sum() < seam.sum()
    active = ~seam
    apply, diagonal, g = normal_equations(V, F, active, rho, 0.0, None, DefectJacobian(F, n), flat=flat)
    res = star_plane_residuals(V, F, active)
    Kj, JK = defect_jacobian(V, F)
    rows = active | flat
    J, Jk = res.J.toarray(), JK.toarray()[rows]
    H = J.T @ (res.w[:, None] * J) + rho * Jk.T @ Jk
    applied = np.column_stack([apply(e) for e in np.eye(3 * n)])
    assert np.allclose(applied, H, rtol=1e-12, atol=1e-12 * np.abs(H).max())
    assert np.allclose(diagonal, np.diag(H), rtol=1e-12)
    assert np.allclose(g, J.T @ (res.w * res.r) + rho * Jk.T @ Kj[rows], rtol=1e-12, atol=1e-15)
    # the flat seams change the model: without them the defect rows of the seams are missing
    _, _, g0 = normal_equations(V, F, active, rho, 0.0, None, DefectJacobian(F, n))
    assert not np.allclose(g, g0)


def test_stuck_peaks_are_stuck_never_neighbours_and_found_in_every_stuck_cluster():
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    V, F = perturbed_sphere(seed=6, subdivisions=2)
    n, rho = len(V), 30.0
    active = np.random.default_rng(0).random(n) < 0.3   # clusters of several sizes
    lam, _ = star_planes(V, F)
    K = angle_defect(V, F)
    # a jittered sphere: every vertex curved, so every active vertex is stuck
    stuck = active & ~((np.abs(K) < 1e-3) & (lam < HINGE_LAMBDA))
    assert stuck.sum() == active.sum()
    peaks = stuck_peaks(V, F, active, rho)
    assert peaks.any() and not (peaks & ~stuck).any()
    E = unique_edges(F)[0]
    assert not (peaks[E[:, 0]] & peaks[E[:, 1]]).any()
    score = lam + rho * K ** 2
    for i in np.flatnonzero(peaks):        # each beats its stuck neighbours
        nb = np.r_[E[E[:, 0] == i, 1], E[E[:, 1] == i, 0]]
        assert (score[i] > score[nb[stuck[nb]]]).all()
    both = stuck[E[:, 0]] & stuck[E[:, 1]]
    G = sp.coo_matrix((np.ones(both.sum()), (E[both, 0], E[both, 1])), shape=(n, n))
    _, label = connected_components(G, directed=False)
    clusters = set(label[stuck])
    assert len(clusters) > 10 and clusters == set(label[peaks])
    assert peaks.sum() > len(clusters)      # large clusters hold more than one peak
    # (nearly) equal scores: every ring of a surface of revolution holds identical stars; its one
    # cluster still has peaks, never two neighbours
    Vt, Ft = rm.cylinder(k=12, rows=4, closed=True)
    Vt = Vt.copy()
    Vt[:, :2] *= (1 + 0.3 * Vt[:, 2] ** 2)[:, None]      # curved along the axis: stuck everywhere
    inner = interior_vertex_mask(Ft, len(Vt))
    tied = stuck_peaks(Vt, Ft, inner, rho)
    Et = unique_edges(Ft)[0]
    assert tied.any() and not (tied[Et[:, 0]] & tied[Et[:, 1]]).any()
    # a flat, hinged vertex is never stuck: an exact cylinder has no peaks
    Vc, Fc = rm.cylinder(k=24, rows=5, closed=False)
    assert not stuck_peaks(Vc, Fc, interior_vertex_mask(Fc, len(Vc)), rho).any()


def test_star_planes_are_the_smallest_eigenpairs_of_the_normal_moments():
    """The Jacobi solver against LAPACK on a perturbed sphere and on exact flat stars (a double zero
    eigenvalue: any unit vector of the tangent plane is a pole)."""
    V, F = perturbed_sphere(seed=2, subdivisions=2)
    lam, u = star_planes(V, F)
    w, U = np.linalg.eigh(vertex_normal_moments(V, F, weighting="area"))
    assert np.allclose(lam, np.maximum(w[:, 0], 0), rtol=0, atol=1e-14)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", u, U[:, :, 0])), 1.0, atol=1e-8)
    Vf = V * np.array([1.0, 1.0, 0.0])                          # squashed flat: one normal per star
    Ff = F[np.cross(Vf[F[:, 1]] - Vf[F[:, 0]], Vf[F[:, 2]] - Vf[F[:, 0]])[:, 2] > 1e-3]
    lam, u = star_planes(Vf, Ff)
    used = np.unique(Ff)
    assert np.all(lam[used] < 1e-15) and np.allclose(u[used, 2], 0.0, atol=1e-12)
    assert np.allclose(np.linalg.norm(u[used], axis=1), 1.0)


def test_ruling_aligned_flips_make_an_irregular_cylinder_hinged_without_moving_a_vertex():
    """Lemma 7.1 from the other side: on an exact cylinder triangulated irregularly, flipping each
    quad to the diagonal closer to the axis (the ruling) turns many stars into hinges though no
    vertex moves; the flips keep the angle floor and spare the seams."""
    from pipeline.geometry.core.quantities import angle_statistics
    from pipeline.geometry.developable.ruling_flips import ruling_aligned_flips

    V, F = rm.random_cylinder(80, 32)
    seam = np.zeros(len(V), dtype=bool)
    G, flips = ruling_aligned_flips(V, F, seam, min_angle_deg=3.0, max_error=1.0)
    assert flips > 0 and len(G) == len(F)
    assert hinge_daf(V, G) > hinge_daf(V, F) + 0.25
    assert angle_statistics(V, G)["min"] >= min(3.0, angle_statistics(V, F)["min"]) - 1e-9
    E = np.sort(np.vstack([G[:, [0, 1]], G[:, [1, 2]], G[:, [2, 0]]]), axis=1)
    d = V[E[:, 1]] - V[E[:, 0]]
    along_axis = np.abs(d[:, 2]) / np.linalg.norm(d, axis=1)
    E0 = np.sort(np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    d0 = V[E0[:, 1]] - V[E0[:, 0]]
    assert np.mean(along_axis > 0.95) > np.mean(np.abs(d0[:, 2]) / np.linalg.norm(d0, axis=1) > 0.95)
    # seams are never touched: with every vertex a seam nothing flips
    H, none = ruling_aligned_flips(V, F, np.ones(len(V), dtype=bool), min_angle_deg=3.0, max_error=1.0)
    assert none == 0 and np.array_equal(H, F)
    # and the flipped mesh is still a consistently oriented manifold of the same genus
    from pipeline.geometry.core.topology import genus, is_consistently_oriented, nonmanifold_edges
    assert len(nonmanifold_edges(G)) == 0 and is_consistently_oriented(G) and genus(G) == genus(F)


def _spot_with_active_stars():
    """The spot mesh of tests/data (welded) and the finish's active vertices on it."""
    from pipeline.geometry.developable.hinge_finish import _active
    from tests.meshdata import MESHES, welded_mesh

    V, F = welded_mesh(MESHES / "spot.obj")
    seam = np.zeros(len(V), bool)
    seam[::7] = True
    return V, F, _active(F, len(V), seam)


def test_the_compiled_normal_product_matches_the_sparse_products_on_a_real_mesh():
    """:func:`normal_matvec` against the scipy expression it replaces, (JᵀWJ + ρ J_KᵀJ_K + H + μI) x,
    on spot with random pull blocks H (symmetric 3×3 per vertex): the sparse part to the last bit
    (the same sums in the same order), the whole product to rounding."""
    from pipeline.geometry.developable.kernels import normal_matvec

    V, F, active = _spot_with_active_stars()
    n, rho, mu = len(V), 30.0, 0.37
    res = star_plane_residuals(V, F, active)
    K, JK = defect_jacobian(V, F)
    Jk = JK[np.flatnonzero(active)]
    rng = np.random.default_rng(4)
    B = rng.standard_normal((n, 3, 3))
    H = np.einsum("nij,nkj->nik", B, B)
    x = rng.standard_normal(3 * n)
    J, w = res.J, res.w
    blocks, cols = J.data.reshape(-1, 9), J.indices.reshape(-1, 9)[:, ::3].astype(np.uint64)
    Kd, Ki, Kp = Jk.data, Jk.indices.astype(np.uint64), Jk.indptr.astype(np.uint64)
    sparse = J.T @ (w * (J @ x)) + rho * (Jk.T @ (Jk @ x))
    got = normal_matvec(blocks, cols, w, Kd, Ki, Kp, rho, np.zeros((0, 3, 3)), 0.0, x)
    assert np.array_equal(got, sparse)
    want = sparse + np.einsum("nij,nj->ni", H, x.reshape(n, 3)).ravel() + mu * x
    got = normal_matvec(blocks, cols, w, Kd, Ki, Kp, rho, H, mu, x)
    assert np.allclose(got, want, rtol=1e-13, atol=1e-13 * np.abs(want).max())
    assert not np.allclose(got, sparse + mu * x, rtol=1e-6)   # the pull blocks do enter


def test_the_compiled_star_moments_are_the_normal_moments_on_a_real_mesh():
    """:func:`area_normal_moments` equals ``vertex_normal_moments(weighting="area")`` bit for bit
    on spot (the same sums in the same order), so :func:`star_planes` keeps its eigenpairs; the
    residuals with planes passed in equal those computing their own."""
    from pipeline.geometry.core.quantities import face_areas, face_normals
    from pipeline.geometry.developable.kernels import area_normal_moments

    V, F, active = _spot_with_active_stars()
    M = area_normal_moments(F, face_normals(V, F), face_areas(V, F), len(V))
    assert np.array_equal(M, vertex_normal_moments(V, F, weighting="area"))
    planes = star_planes(V, F)
    a, b = star_plane_residuals(V, F, active), star_plane_residuals(V, F, active, planes)
    assert np.array_equal(a.r, b.r) and np.array_equal(a.J.data, b.J.data) and np.array_equal(a.lam, b.lam)


def test_the_compiled_residual_rows_match_a_numpy_assembly_on_a_real_mesh():
    """:func:`star_plane_residuals` (compiled rows) against the numpy assembly it replaced, written
    out here, on spot: the same residuals, weights and Jacobian entries, to the last bit."""
    import scipy.sparse as sp

    V, F, active = _spot_with_active_stars()
    n = len(V)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    nf = np.cross(e1, e2)
    length = np.maximum(np.linalg.norm(nf, axis=1), 1e-300)
    N, area = nf / length[:, None], 0.5 * length
    lam, U = star_planes(V, F)
    star_area = np.bincount(F.ravel(), weights=np.repeat(area, 3), minlength=n)
    corner = np.flatnonzero(active[F].ravel())
    rv, rf = F.ravel()[corner], corner // 3
    r = np.einsum("ij,ij->i", U[rv], N[rf])
    w = area[rf] / np.maximum(star_area[rv], 1e-300)
    g = (U[rv] - r[:, None] * N[rf]) / length[rf][:, None]
    gb, gc = np.cross(e2[rf], g), np.cross(g, e1[rf])
    cols = (3 * F[rf][:, :, None] + np.arange(3)).reshape(-1)
    J = sp.csr_matrix((np.concatenate([-(gb + gc), gb, gc], axis=1).ravel(), cols, np.arange(0, 9 * len(r) + 1, 9)),
                      shape=(len(r), 3 * n))
    res = star_plane_residuals(V, F, active)
    assert np.allclose(res.r, r, rtol=0, atol=1e-15) and np.array_equal(res.w, w)
    assert np.array_equal(res.J.indices, J.indices) and np.array_equal(res.J.indptr, J.indptr)
    assert np.allclose(res.J.data, J.data, rtol=1e-13, atol=1e-13 * np.abs(J.data).max())
    assert np.array_equal(res.lam, lam)
