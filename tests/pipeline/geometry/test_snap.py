"""The least-motion snap onto K = 0 (pipeline.geometry.developable.snap)."""

import numpy as np
import trimesh

from pipeline.geometry.core.quantities import angle_defect
from pipeline.geometry.core.topology import boundary_vertex_mask
from pipeline.geometry.developable.metrics import developability_metrics
from pipeline.geometry.developable.snap import snap_flat


def test_snap_flattens_nearly_flat_vertices_with_little_motion():
    """A gently bumped cylinder: every interior |K| < 1e-2 goes to ~0; vertices move ≪ the bump."""
    cyl = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=24)
    side = np.abs(cyl.face_normals[:, 2]) < 1e-6
    m = trimesh.Trimesh(cyl.vertices, cyl.faces[side], process=True).subdivide()
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    rng = np.random.default_rng(0)
    V = V + 1e-2 * rng.standard_normal(V.shape)  # out-of-plane noise: |K| ~ 1e-3..1e-2
    before = developability_metrics(V, F)
    X, stats = snap_flat(V, F, cutoff=1e-2, iterations=20, min_angle_deg=1.0)
    after = developability_metrics(X, F)
    assert stats["snap_constraints"] > 0 and stats["snap_max_abs_K"] < 1e-8
    # every vertex below the cutoff is now flat (DAF -> the fraction below 1e-2), motion ~ the noise
    assert before["daf"] < 0.4
    assert after["daf"] >= before["vertex_fraction_K_1e-2"] - 0.02
    assert np.linalg.norm(X - V, axis=1).max() < 0.05


def test_snap_leaves_free_seam_vertices_alone():
    """With ``free`` (the seams) those vertices are never constraints: every other vertex goes to
    K = 0 and the free ones take up the curvature."""
    cyl = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=24)
    side = np.abs(cyl.face_normals[:, 2]) < 1e-6
    m = trimesh.Trimesh(cyl.vertices, cyl.faces[side], process=True).subdivide().subdivide()
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    rng = np.random.default_rng(1)
    V = V + 1e-2 * rng.standard_normal(V.shape)
    interior = ~boundary_vertex_mask(F, len(V))
    free = interior & (np.abs(V[:, 2]) < 0.3)  # the middle ring: seam vertices (rings at z = 0, ±0.75)
    assert 0 < free.sum() < (interior & ~free).sum()
    X, stats = snap_flat(V, F, cutoff=1.0, iterations=30, min_angle_deg=1.0, free=free)
    K = np.abs(angle_defect(X, F))
    assert stats["snap_constraints"] == int((interior & ~free).sum())
    # all constraints met but the few released because meeting them would damage a face
    assert stats["snap_max_abs_K"] < 1e-8
    assert np.sum(K[interior & ~free] > 1e-8) <= stats["snap_dropped"] < 0.05 * stats["snap_constraints"]
    assert np.abs(angle_defect(V, F))[free].sum() > 1e-3 and K[free].max() > 1e-4


def test_solve_spd_solves_the_snap_normal_system():
    """The symmetric-mode factorisation solves J Jᵀ + μI (the snap's system on a noisy sphere) to
    a small residual and agrees with the general sparse solver."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from pipeline.geometry.developable.defect import DefectJacobian
    from pipeline.geometry.developable.snap import solve_spd

    m = trimesh.creation.icosphere(subdivisions=3)
    V = m.vertices + 0.01 * np.random.default_rng(3).standard_normal(m.vertices.shape)
    K, J = DefectJacobian(m.faces, len(V))(V)
    A = (J @ J.T).tocsc()
    A = A + 1e-6 * float(A.diagonal().mean()) * sp.identity(A.shape[0], format="csc")
    y = solve_spd(A, K)
    assert np.linalg.norm(A @ y - K) <= 1e-9 * np.linalg.norm(K)
    assert np.allclose(y, spla.spsolve(A, K), rtol=1e-6, atol=1e-9 * np.abs(y).max())


def test_defect_jacobian_pattern_reused_matches_fresh_build():
    """DefectJacobian evaluated at a second position equals the one-off defect_jacobian there,
    and its rows are the finite differences of K."""
    from pipeline.geometry.developable.defect import DefectJacobian, defect_jacobian

    m = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(5)
    V0 = m.vertices + 0.02 * rng.standard_normal(m.vertices.shape)
    V1 = V0 + 0.01 * rng.standard_normal(V0.shape)
    jac = DefectJacobian(m.faces, len(V0))
    jac(V0)
    K1, J1 = jac(V1)
    K2, J2 = defect_jacobian(V1, m.faces)
    assert np.array_equal(K1, K2)
    assert abs(J1 - J2).max() <= 1e-12 * abs(J2).max()
    d = 1e-7 * rng.standard_normal(V1.shape)
    K3, _ = jac(V1 + d)
    assert np.allclose(K3 - K1, J1 @ d.ravel(), rtol=1e-4, atol=1e-12)


def test_defect_jacobian_equals_an_independent_coo_assembly_on_a_real_mesh():
    """The precomputed pattern and its compiled slot sums against a plain COO → CSR assembly of
    ∇K_v = −Σ_f ∇θ_v^f from the corner-angle gradients, on spot: the same pattern, the same values."""
    import scipy.sparse as sp

    from pipeline.geometry.developable.defect import DefectJacobian, corner_angle_gradients
    from tests.meshdata import MESHES, welded_mesh

    V, F = welded_mesh(MESHES / "spot.obj")
    n = len(V)
    Gj, Gk = corner_angle_gradients(V, F)
    rows, cols, vals = [], [], []
    for i in range(3):
        for col, g in ((F[:, i], Gj[:, i] + Gk[:, i]), (F[:, (i + 1) % 3], -Gj[:, i]), (F[:, (i + 2) % 3], -Gk[:, i])):
            for d in range(3):
                rows.append(F[:, i]), cols.append(3 * col + d), vals.append(g[:, d])
    ref = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, 3 * n)).tocsr()
    ref.sum_duplicates()
    ref.sort_indices()
    _, J = DefectJacobian(F, n)(V)
    assert np.array_equal(J.indptr, ref.indptr) and np.array_equal(J.indices, ref.indices)
    assert np.allclose(J.data, ref.data, rtol=1e-12, atol=1e-12 * np.abs(ref.data).max())


def test_compiled_corner_angle_gradients_match_the_numpy_formula_on_a_real_mesh():
    """corner_angle_gradients (compiled) against (C.3) evaluated with numpy on spot, and the angle
    gradients sum to zero over a face's corners' vertices (rotation and scale invariance of θ)."""
    from pipeline.geometry.core.quantities import face_normals
    from pipeline.geometry.developable.defect import corner_angle_gradients
    from tests.meshdata import MESHES, welded_mesh

    V, F = welded_mesh(MESHES / "spot.obj")
    Gj, Gk = corner_angle_gradients(V, F)
    N = face_normals(V, F)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        eij, eik = V[F[:, j]] - V[F[:, i]], V[F[:, k]] - V[F[:, i]]
        want_j = -np.cross(N, eij) / (eij * eij).sum(axis=1, keepdims=True)
        want_k = np.cross(N, eik) / (eik * eik).sum(axis=1, keepdims=True)
        scale = np.abs(want_j).max()
        assert np.allclose(Gj[:, i], want_j, rtol=1e-13, atol=1e-13 * scale)
        assert np.allclose(Gk[:, i], want_k, rtol=1e-13, atol=1e-13 * scale)
    # Σ over a face's three corners of ∇θ at each vertex: the angle sum π is constant
    total = np.zeros((len(F), 3, 3))
    for i in range(3):
        total[:, i] -= Gj[:, i] + Gk[:, i]
        total[:, (i + 1) % 3] += Gj[:, i]
        total[:, (i + 2) % 3] += Gk[:, i]
    assert np.abs(total).max() <= 1e-9 * np.abs(Gj).max()


def test_compiled_corner_angles_equal_the_numpy_ones_on_a_real_mesh():
    """corner_angles_jit (compiled sines and cosines) against quantities.corner_angles on spot and
    on a copy with a collapsed edge (a zero-length edge's corners get angle 0 in both), bit for bit."""
    from pipeline.geometry.core.quantities import corner_angles
    from pipeline.geometry.developable.defect import corner_angles_jit
    from tests.meshdata import MESHES, welded_mesh

    V, F = welded_mesh(MESHES / "spot.obj")
    assert np.array_equal(corner_angles_jit(V, F), corner_angles(V, F))
    V2 = V.copy()
    V2[F[0, 1]] = V2[F[0, 0]]
    got = corner_angles_jit(V2, F)
    assert np.array_equal(got, corner_angles(V2, F)) and got[0, 0] == 0.0
