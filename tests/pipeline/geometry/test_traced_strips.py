"""Patches of traced rulings (pipeline.geometry.rulings.traced_strips): Lipschitz trim, strip twist and fold
measures, the coplanar turn, and whole patches on irregularly triangulated exact developables."""

import numpy as np
import pytest

from pipeline.geometry.rulings import tracing as RT
from pipeline.geometry.rulings import traced_strips as TS
from pipeline.geometry.core.quantities import angle_defect, face_areas
from pipeline.geometry.rulings.edge_strips import default_dihedral_tol
from tests import ruled_meshes as rm

APEX = np.array([0.0, 0.0, 3.0])


def angle_to(u, v):
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.abs(np.sum(u * v, axis=-1)), 0, 1)))


def test_lipschitz_envelope_properties():
    rng = np.random.default_rng(1)
    s = np.sort(rng.uniform(0, 10, 40))
    x = rng.uniform(0, 5, 40)
    y = TS.lipschitz_envelope(x, s, 0.7)
    assert np.all(y <= x + 1e-12)
    assert np.all(np.abs(y[:, None] - y[None, :]) <= 0.7 * np.abs(s[:, None] - s[None, :]) + 1e-12)
    # the largest such: raising any entry breaks either bound
    for j in range(40):
        z = y.copy()
        z[j] += 1e-6
        assert z[j] > x[j] or np.any(np.abs(z[j] - z) > 0.7 * np.abs(s[j] - s) + 1e-12)
    smooth = 1.0 + 0.1 * s
    assert np.allclose(TS.lipschitz_envelope(smooth, s, 0.7), smooth)     # already within the slope


def test_strip_twist_and_normal_angle():
    A = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]])
    B = A + [0, 1, 0]
    assert np.allclose(TS.strip_twist(A, B - A), 0) and np.allclose(TS.strip_normal_angle(A, B)[:2], 0)
    Bt = B.copy()
    Bt[1, 2] = 0.1          # ruling 1 leaves the plane: both strips twist
    assert np.all(np.abs(TS.strip_twist(A, Bt - A)) > 0.05) and np.all(TS.strip_normal_angle(A, Bt)[:2] > 0.05)
    Bx = np.array([[1, 1, 0], [0, 1, 0], [2, 1, 0.0]])      # rulings 0 and 1 cross: the strip folds
    assert TS.strip_normal_angle(A, Bx)[0] == pytest.approx(np.pi)
    Br = np.array([[0, 1, 0], [0.5, 0.2, 0], [2, 1, 0.0]])  # planar but with a reflex corner at B_1
    assert TS.strip_normal_angle(A, Br)[0] == pytest.approx(np.pi)


def test_a_triangle_strip_is_flat_and_a_fan_twists_only_when_its_rulings_leave_a_plane():
    """A strip whose rulings share one end (a rail of zero length: a cone's apex, or a vertex two
    edge rulings share) is a flat triangle: no twist, whichever rail is the point. A fan of such
    triangles out of one plane is a cone; each strip of it is still flat, while a strip with one
    ruling lifted off its triangle's plane is not a triangle any more and twists."""
    apex = np.zeros((4, 3))
    ends = np.array([[1, 0, 0], [1, 0.4, 0], [1, 0.8, 0.3], [1, 1.2, 0.9]])
    assert np.allclose(TS.strip_normal_angle(apex, ends)[:3], 0, atol=1e-12)
    assert np.allclose(TS.strip_normal_angle(ends, apex)[:3], 0, atol=1e-12)
    # rotated and scaled: still flat (the test of a point rail is relative to the rulings' length)
    R = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))[0]
    assert np.allclose(TS.strip_normal_angle(1e-3 * apex @ R.T + 5, 1e-3 * ends @ R.T + 5)[:3], 0, atol=1e-6)
    A = apex.copy()
    A[1] = [0, 0, 0.2]        # ruling 1 starts elsewhere: strips 0 and 1 are quads that twist
    assert np.all(TS.strip_normal_angle(A, ends)[:2] > 0.05)


def test_strip_normal_angle_is_the_twist_milling_measures_on_the_linear_ruled_surface():
    """On every strip of slightly twisted random patches the measure bounds the largest angle between
    the end normals of the bilinear surface's rulings, as the milling stage samples it on the fitted
    degree-1 B-spline (an independent evaluation), so a patch kept under the limit is milled under it;
    the corner normals alone fall short of it."""
    from pipeline.fabrication.ruled_surface import fit_ruled_patch, ruling_twist, sample_parameters

    rng = np.random.default_rng(3)
    for _ in range(20):
        k = 5
        A = np.c_[np.arange(k) * 1.0, np.zeros(k), np.zeros(k)] + rng.normal(0, 0.02, (k, 3))
        B = A + [0.0, 3.0, 0.0] + rng.normal(0, 0.05, (k, 3))
        patch = fit_ruled_patch(A, B, degree=1)
        tw = ruling_twist(patch, sample_parameters(patch.u, 8)).reshape(-1)
        # a sample at a knot belongs to the span after it (the spline's derivative there); the last
        # span also owns the end sample
        per_span = np.array([tw[8 * j:8 * j + (9 if j == k - 2 else 8)].max() for j in range(k - 1)])
        got = TS.strip_normal_angle(A, B)[:k - 1]
        assert np.all(got >= per_span - 1e-9)
    # a traced strip of the developed spot (mm) whose corner normals agree within 1.3° while its
    # middle rulings twist by 2.5°: the corners alone let it pass a 2° limit
    A = np.array([[8.156, -19.668, -11.426], [4.063, -22.970, -9.545]])
    B = np.array([[-7.780, -23.586, -10.203], [-5.484, -26.585, -8.051]])
    patch = fit_ruled_patch(A, B, degree=1)
    twist = ruling_twist(patch, sample_parameters(patch.u, 8)).max()
    corners = max(np.arccos(np.dot(m, n) / np.linalg.norm(m) / np.linalg.norm(n))
                  for m in [np.cross(A[1] - A[0], B[0] - A[0])]
                  for n in (np.cross(B[1] - B[0], B[0] - A[0]), np.cross(A[1] - A[0], B[1] - A[1]),
                            np.cross(B[1] - B[0], B[1] - A[1])))
    assert corners < np.radians(2.0) < twist
    assert TS.strip_normal_angle(A, B)[0] == pytest.approx(twist, abs=1e-9)


def test_coplanar_rulings_flatten_the_strips_and_respect_the_bound():
    rng = np.random.default_rng(2)
    t = np.linspace(0, 2, 12)
    q = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], 1)          # seeds on a circle
    n = q.copy()                                                        # cylinder normals
    d = np.tile([0.0, 0.0, 1.0], (12, 1))
    c = np.cross(n, d)
    noisy = np.cos(0.03) * d + np.sin(rng.uniform(-0.03, 0.03, 12))[:, None] * c
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    length = np.full(12, 2.0)
    before = np.abs(TS.strip_twist(q, noisy))
    out = TS.coplanar_rulings(q, noisy, n, length, stiffness=1e6, max_turn=np.radians(10))
    assert np.abs(TS.strip_twist(q, out)).max() < 1e-3 * before.max()
    assert np.allclose(np.einsum("ij,ij->i", out, n), 0, atol=1e-12)   # still in the tangent planes
    turn = angle_to(out, noisy)
    assert turn.max() <= 10 + 1e-9
    tight = TS.coplanar_rulings(q, noisy, n, length, stiffness=1e6, max_turn=np.radians(0.1))
    assert angle_to(tight, noisy).max() <= 0.1 + 1e-9


@pytest.mark.parametrize("mesh,true_dir", [
    (lambda: rm.random_cylinder(80, 32), lambda p: np.tile([0.0, 0.0, 1.0], (len(p), 1))),
    (lambda: rm.random_cone(80, 32), lambda p: APEX - p),
])
def test_patches_cover_an_irregular_developable(mesh, true_dir):
    """Where no ruling is a mesh edge, the traced patches still cover almost all of the surface with
    rulings along the true ones, planar strips (≤ 2°), and every strip face within half a spacing."""
    V, F = mesh()
    h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    fld = RT.face_ruling_field(V, F, smoothing=1)
    K = angle_defect(V, F)
    allowed = RT.curved_developable_faces(F, fld, K, 0.5 * default_dihedral_tol(V, F), 1.0, 5e-3)
    res = TS.trace_patches(V, F, allowed, fld, h)
    area = face_areas(V, F)
    assert area[res.face_patch >= 0].sum() / area.sum() > 0.9
    A = np.concatenate([p.A for p in res.patches])
    B = np.concatenate([p.B for p in res.patches])
    err = angle_to(B - A, true_dir(0.5 * (A + B)))
    assert np.median(err) < 0.3 and np.percentile(err, 90) < 1.5
    for p in res.patches:
        assert np.all(TS.strip_normal_angle(p.A, p.B)[:-1] <= np.radians(2.0) + 1e-12)
        assert np.all(np.linalg.norm(p.B - p.A, axis=1) >= 2 * h - 1e-12)
    assert set(np.unique(res.face_strip[res.face_patch >= 0])) <= set(range(max(len(p.A) for p in res.patches)))


def test_patches_are_invariant_under_rigid_motion():
    V, F = rm.random_cone(40, 16)
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    t = np.array([0.3, -2.0, 5.0])

    def run(V):
        h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
        fld = RT.face_ruling_field(V, F, smoothing=1)
        allowed = RT.curved_developable_faces(F, fld, angle_defect(V, F), 0.5 * default_dihedral_tol(V, F), 1.0, 5e-3)
        return TS.trace_patches(V, F, allowed, fld, h)

    a, b = run(V), run(V @ Q.T + t)
    assert np.array_equal(a.face_patch, b.face_patch) and len(a.patches) == len(b.patches) > 0
    for p, q in zip(a.patches, b.patches):
        # the same rulings; the eigenvector sign may differ, which walks the spine the other way
        # (order reversed and the rails swapped, since rail B is on the left of the walk)
        pa, pb = p.A @ Q.T + t, p.B @ Q.T + t
        same = np.allclose(pa, q.A, atol=1e-8) and np.allclose(pb, q.B, atol=1e-8)
        flipped = np.allclose(pb[::-1], q.A, atol=1e-8) and np.allclose(pa[::-1], q.B, atol=1e-8)
        assert same or flipped


def test_no_patches_without_allowed_faces():
    V, F = rm.random_cylinder(20, 8)
    fld = RT.face_ruling_field(V, F)
    res = TS.trace_patches(V, F, np.zeros(len(F), bool), fld, 0.1)
    assert res.patches == [] and np.all(res.face_patch == -1)


@pytest.mark.parametrize("kind", ["tangent", "wave"])
def test_patches_on_fanning_and_inflected_developables(kind):
    """A tangent developable (rulings fan out) and a wave cylinder (two inflection rulings, flat
    there): the orthogonal spines leave through the boundary or stop at the flat lines, so the cover
    is lower (about 75-80 %) but every strip is still planar and the wave's rulings are near the
    true direction."""
    V, F = rm.random_developable(kind)
    h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    fld = RT.face_ruling_field(V, F, smoothing=1)
    allowed = RT.curved_developable_faces(F, fld, angle_defect(V, F), 0.5 * default_dihedral_tol(V, F), 1.0, 5e-3)
    res = TS.trace_patches(V, F, allowed, fld, h)
    area = face_areas(V, F)
    assert area[res.face_patch >= 0].sum() / area.sum() > 0.65
    for p in res.patches:
        assert np.all(TS.strip_normal_angle(p.A, p.B)[:-1] <= np.radians(2.0) + 1e-12)
    if kind == "wave":
        d = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
        A = np.concatenate([p.A for p in res.patches])
        B = np.concatenate([p.B for p in res.patches])
        err = angle_to(B - A, d)
        # less accurate than on the cylinder: near the inflections the surface is almost flat and the
        # constant-normal test has little bend to work with
        assert np.median(err) < 1.0 and np.percentile(err, 90) < 3.5


def _seam_across(V, F, a_ang: float, b_ang: float, z: float) -> list:
    """The shortest edge path between the vertices nearest ``(angle, z)`` at two angles of a cylinder:
    a seam curve running across its (vertical) rulings."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    from pipeline.geometry.core.topology import unique_edges

    E, _ = unique_edges(F)
    w = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    G = coo_matrix((np.r_[w, w], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(len(V),) * 2)
    ang = np.arctan2(V[:, 1], V[:, 0])
    a = int(np.argmin(np.abs(ang - a_ang) + np.abs(V[:, 2] - z)))
    b = int(np.argmin(np.abs(ang - b_ang) + np.abs(V[:, 2] - z)))
    _, pred = dijkstra(G.tocsr(), indices=a, return_predecessors=True)
    chain = [b]
    while chain[-1] != a:
        chain.append(int(pred[chain[-1]]))
    return chain


def test_rulings_run_up_to_a_seam_but_not_across_it():
    """A seam curve (its vertices given |K| = 0.1) across an irregular cylinder: with
    ``seam_corners=0`` no ruling enters a face touching it; with 1 the rulings reach into those faces
    (more cover, still along the true rulings) but stop at the seam, since a face with a seam edge has
    two seam corners; with 2 they run across it."""
    V, F = rm.random_cylinder(80, 32)
    chain = _seam_across(V, F, 0.05, np.pi - 0.05, 1.0)
    K = angle_defect(V, F)
    assert np.abs(K).max() < 5e-3
    K[chain] = 0.1
    h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    fld = RT.face_ruling_field(V, F, smoothing=1)
    area = face_areas(V, F)
    touch = np.isin(F, chain).any(axis=1)
    ang = np.arctan2(V[chain, 1], V[chain, 0])
    order = np.argsort(ang)

    def run(seam_corners):
        allowed = RT.curved_developable_faces(F, fld, K, 0.5 * default_dihedral_tol(V, F), 1.0, 5e-3, seam_corners)
        res = TS.trace_patches(V, F, allowed, fld, h)
        A = np.concatenate([p.A for p in res.patches])
        B = np.concatenate([p.B for p in res.patches])
        # signed heights of the ends over the seam at the ruling's angle (the seam zigzags by a
        # fraction of h about this interpolation): a ruling across the seam has ends far on both sides
        mid = 0.5 * (A + B)
        zc = np.interp(np.arctan2(mid[:, 1], mid[:, 0]), ang[order], V[chain, 2][order])
        across = np.minimum(np.abs(A[:, 2] - zc), np.abs(B[:, 2] - zc)) * ((A[:, 2] - zc) * (B[:, 2] - zc) < 0)
        near = area[(res.face_patch >= 0) & touch].sum() / area[touch].sum()
        return area[res.face_patch >= 0].sum() / area.sum(), near, across.max(), angle_to(B - A, [0.0, 0.0, 1.0])

    c0, near0, across0, _ = run(0)
    c1, near1, across1, err1 = run(1)
    c2, _, across2, _ = run(2)
    assert near0 == 0 and across0 == 0
    assert near1 > 0.4 and c1 > c0 and across1 < 0.25 * h
    assert np.median(err1) < 0.5 and np.percentile(err1, 90) < 1.5
    assert across2 > 10 * h


@pytest.mark.parametrize("gap", [1.0, 0.5])
def test_no_spine_starts_within_the_gap_of_an_earlier_spine(gap):
    """Every spine starts at a face centroid at least ``spine_gap`` spacings from every earlier spine;
    a seam across the cylinder (faces with a seam edge are not traced) makes spines fail and new ones
    start beside them.  The smaller gap starts some spines closer than one spacing."""
    from scipy.spatial import cKDTree

    V, F = rm.random_cylinder(80, 32)
    K = angle_defect(V, F)
    K[_seam_across(V, F, 0.05, np.pi - 0.05, 1.0)] = 0.1
    h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    fld = RT.face_ruling_field(V, F, smoothing=1)
    allowed = RT.curved_developable_faces(F, fld, K, 0.5 * default_dihedral_tol(V, F), 1.0, 5e-3, 1)
    res = TS.trace_patches(V, F, allowed, fld, h, spine_gap=gap)
    cen = cKDTree(V[F].mean(axis=1))
    starts = []
    for P in res.spines:
        d, _ = cen.query(P)
        assert d.min() < 1e-12                        # the start face's centroid is on the spine
        starts.append(P[np.argmin(d)])
    gaps = [cKDTree(np.vstack(res.spines[:i])).query(starts[i])[0] for i in range(1, len(starts))]
    assert len(gaps) >= 3 and min(gaps) >= gap * h - 1e-12
    if gap < 1:
        assert min(gaps) < h


def test_links_refuse_crossing_rulings_but_not_ends_sliding_along_them():
    """Two rulings bound a strip when neither crosses the other's line.  An oblique spine tangent and
    an end that slides back along its ruling (fanning rulings, trimmed ends) still link; rulings that
    cross (an X), or one ending behind the other's line, do not; nor do rulings turning past the limit."""
    o = np.tile(np.array([1.0, 0.5, 0.0]) / np.sqrt(1.25), (2, 1))
    ok = np.ones(2, bool)

    def link(A1, B1, max_turn=np.radians(30.0)):
        A = np.array([[0.0, 0.0, 0.0], A1])
        B = np.array([[0.0, 1.0, 0.0], B1])
        return bool(TS._links(A, B, o, ok, max_turn, closed=False)[0])

    assert link([0.05, -0.3, 0.0], [0.08, 1.0, 0.0])          # rail A steps back along o, not across
    assert link([0.1, 0.0, 0.0], [0.1, 1.0, 0.0])
    assert not link([0.1, 0.0, 0.0], [-0.1, 1.0, 0.0])        # an X: ruling 2 crosses ruling 1
    assert not link([-0.05, 0.0, 0.0], [-0.05, 1.0, 0.0])     # behind
    assert not link([0.1, 0.0, 0.0], [0.7, 1.0, 0.0])         # turned by 31°
    assert link([0.1, 0.0, 0.0], [0.7, 1.0, 0.0], np.radians(35.0))


def test_without_a_spine_cap_tracing_goes_on_until_nothing_is_left_to_start():
    """``max_spines=None`` traces until no uncovered component holds 4 spacing² of faces a spine may
    start on (every such face lies within the gap of an earlier spine): a cap stops earlier and
    covers less.  Three seams half way round the cylinder leave pockets that one spine cannot reach."""
    from scipy.spatial import cKDTree

    from pipeline.geometry.core.topology import face_adjacency, face_components

    V, F = rm.random_cylinder(80, 32)
    K = angle_defect(V, F)
    for i, z in enumerate([0.5, 1.0, 1.5]):
        a = 0.05 if i % 2 == 0 else -np.pi + 0.05
        K[_seam_across(V, F, a, a + np.pi - 0.1, z)] = 0.1
    h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    fld = RT.face_ruling_field(V, F, smoothing=1)
    allowed = RT.curved_developable_faces(F, fld, K, 0.5 * default_dihedral_tol(V, F), 1.0, 5e-3, 1)
    area = face_areas(V, F)
    free_run = TS.trace_patches(V, F, allowed, fld, h, max_spines=None)
    capped = TS.trace_patches(V, F, allowed, fld, h, max_spines=2)
    assert capped.stats["spines"] == 2 < free_run.stats["spines"]
    assert area[free_run.face_patch >= 0].sum() > 1.2 * area[capped.face_patch >= 0].sum()
    assert area[free_run.face_patch >= 0].sum() > 0.95 * area[allowed].sum()
    # the stopping rule holds at the end: what is left to start on is near a spine or in small pieces
    cen = V[F].mean(axis=1)
    near = cKDTree(np.vstack(free_run.spines)).query(cen)[0] <= h * (1 + 1e-9)
    free = allowed & (free_run.face_patch < 0)
    startable = free & ~near
    _, lab = face_components(face_adjacency(F), free)
    left = np.bincount(lab[startable], weights=area[startable]) if startable.any() else np.zeros(1)
    assert left.max() < 4 * h * h


def test_end_rulings_extend_a_traced_patch_along_the_generators_where_faces_are_free():
    """A traced patch of three generators in the middle of an irregular half cylinder (at 87°, 90°,
    93°, a step of about the mesh's edge length) gets one generator more beyond each end per round
    (84° and 96°, then 81° and 99°), exact to the mesh's faceting (under 0.5°) with their ends on the
    mesh; where the faces beyond one end are another patch's (not claimable) that end stays; a closed
    patch is left as it is."""
    from pipeline.geometry.core.distance import MeshDistance

    V, F = rm.random_cylinder(80, 32)
    md = MeshDistance(V, F)
    t = np.radians([87.0, 90.0, 93.0])
    A = np.stack([np.cos(t), np.sin(t), 0.2 + 0 * t], 1)
    B = np.stack([np.cos(t), np.sin(t), 1.8 + 0 * t], 1)
    patch = TS.TracedPatch(A=A, B=B, polylines=[np.stack([a, b]) for a, b in zip(A, B)], straightness=np.zeros(3))
    free = np.ones(len(F), dtype=bool)
    out, grown = TS.with_end_rulings([patch], md, np.radians(8.0), 0.01, 0.5, free)
    assert grown.tolist() == [[True, True]]
    out, grown = TS.with_end_rulings(out, md, np.radians(8.0), 0.01, 0.5, free, ends=np.array([[True, False]]))
    assert grown.tolist() == [[True, False]] and len(out[0].A) == 6      # only the allowed end
    out, grown = TS.with_end_rulings(out, md, np.radians(8.0), 0.01, 0.5, free, ends=np.array([[False, True]]))
    p = out[0]
    assert grown.tolist() == [[False, True]] and len(p.A) == 7 and len(p.polylines) == 7 and len(p.straightness) == 7
    ang = np.degrees(np.arctan2(0.5 * (p.A + p.B)[:, 1], 0.5 * (p.A + p.B)[:, 0]))
    assert np.allclose(ang, [81, 84, 87, 90, 93, 96, 99], atol=0.2)
    assert np.all(angle_to(p.B - p.A, np.array([0.0, 0.0, 1.0])) < 0.5)
    new = [0, 1, 5, 6]
    assert md.query(np.vstack([p.A[new], p.B[new]]))[1].max() < 1e-9      # snapped onto the mesh
    assert np.array_equal(p.A[2:5], A) and np.all(p.straightness[new] == 0)
    # faces beyond 93.5° belong to another patch: only the low end grows
    cen = V[F].mean(axis=1)
    taken = np.degrees(np.arctan2(cen[:, 1], cen[:, 0])) > 93.5
    (q,), grown = TS.with_end_rulings([patch], md, np.radians(8.0), 0.01, 0.5, ~taken)
    assert grown.tolist() == [[True, False]] and np.allclose(q.A[1:], A)
    closed = TS.TracedPatch(A=A, B=B, polylines=list(patch.polylines), straightness=np.zeros(3), closed=True)
    (c,), grown = TS.with_end_rulings([closed], md, np.radians(8.0), 0.01, 0.5, free)
    assert not grown.any() and c is closed
