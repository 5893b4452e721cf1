"""BFF / LSCM / overlap / cutting helpers on synthetic developable pieces.

The shape builders here (cut cylinder, cut cone, capped prism, square-section torus, flat disk) are
also used by tests/stages/test_flatten.py.
"""

import numpy as np
import pytest
from scipy.spatial import Delaunay

from pipeline.geometry.parameterization.bff import bff_flatten
from pipeline.geometry.parameterization.lscm import lscm_flatten
from pipeline.geometry.parameterization.overlap import glue_mismatch, piece_overlap, signed_uv_areas, triangle_stretch
from pipeline.geometry.parameterization.pieces import split_vertices
from pipeline.geometry.parameterization.splitting import split_piece
from pipeline.geometry.core.topology import boundary_loops, euler_characteristic, unique_edges
from pipeline.geometry.core.quantities import face_areas


# --------------------------------------------------------------------------- shape builders


def _grid_faces(cols, rows, index):
    F = []
    for j in range(cols):
        for k in range(rows):
            a, b, c, d = index(j, k), index(j + 1, k), index(j + 1, k + 1), index(j, k + 1)
            F += [(a, b, c), (a, c, d)]
    return np.asarray(F, dtype=np.int64)


def cut_cylinder(r=1.0, h=2.0, nt=24, nz=6):
    """Cylinder cut along the generator θ = 0: returns (V, F, source)."""
    t = np.linspace(0, 2 * np.pi, nt + 1)
    z = np.linspace(0, h, nz + 1)
    V = np.array([(r * np.cos(a), r * np.sin(a), zz) for a in t for zz in z])
    idx = lambda j, k: j * (nz + 1) + k
    F = _grid_faces(nt, nz, idx)
    source = np.arange(len(V))
    source[nt * (nz + 1):] = np.arange(nz + 1)
    V[nt * (nz + 1):] = V[: nz + 1]
    return V, F, source


def cut_cone(rays, radii):
    """Cone with apex 0 over unit ``rays`` (k,3, cyclic), points ``r·ray`` for r in ``radii``, cut along
    ray 0 (the apex stays one vertex, the tip of the slit). Exactly developable away from the apex."""
    k, nr = len(rays), len(radii)
    R = np.vstack([rays, rays[:1]])
    V = np.vstack([[0, 0, 0]] + [r * R[j] for j in range(k + 1) for r in radii])
    idx = lambda j, i: 1 + j * nr + i
    F = [(0, idx(j + 1, 0), idx(j, 0)) for j in range(k)]
    F = np.vstack([np.asarray(F), _grid_faces(k, nr - 1, lambda j, i: idx(j, i))]).astype(np.int64)
    source = np.arange(len(V))
    source[idx(k, 0): idx(k, 0) + nr] = np.arange(idx(0, 0), idx(0, 0) + nr)
    # orient: normals away from the axis
    from pipeline.geometry.core.quantities import face_normals
    c = V[F].mean(axis=1)
    if np.sum(np.einsum("ij,ij->i", face_normals(V, F), c - c.mean(axis=0))) < 0:
        F = F[:, ::-1].copy()
    return V, F, source


def cone_rays(k=32, half_angle=0.6, wave=0.0, waves=3):
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    R = np.stack([np.sin(half_angle) * np.cos(t), np.sin(half_angle) * np.sin(t),
                  -np.cos(half_angle) + wave * np.sin(waves * t)], axis=1)
    return R / np.linalg.norm(R, axis=1, keepdims=True)


def apply_cut(V, F, cut_pairs):
    """Cut a mesh along the given vertex pairs (edges): returns (V_cut, F_cut, source)."""
    E, fe = unique_edges(F)
    key = lambda P: np.minimum(P[:, 0], P[:, 1]) * len(V) + np.maximum(P[:, 0], P[:, 1])
    mask = np.isin(key(E), key(np.asarray(cut_pairs)))
    Fc, parent = split_vertices(F, mask, E, fe)
    return V[parent], Fc, parent


def capped_prism(nsides=6, r=1.0, h=1.5, nz=4, rings=3):
    """Closed prism over a regular polygon: side walls (nz rows), caps as fans with rings. Returns (V, F,
    cut pairs) where the cut is the classic net tree: top rim minus one edge, one vertical edge, bottom
    rim minus one edge."""
    t = 2 * np.pi * np.arange(nsides) / nsides
    poly = np.stack([r * np.cos(t), r * np.sin(t)], axis=1)
    # side walls: subdivide each side edge into 2 segments
    per = 2
    ring = np.vstack([poly[i] + (poly[(i + 1) % nsides] - poly[i]) * s / per
                      for i in range(nsides) for s in range(per)])
    nr = len(ring)
    z = np.linspace(0, h, nz + 1)
    V = [np.array([p[0], p[1], zz]) for zz in z for p in ring]
    idx = lambda j, k: k * nr + (j % nr)
    F = _grid_faces(nr, nz, idx).tolist()
    # caps: concentric rings towards the centre
    def cap(k_level, top):
        nonlocal V, F
        levels = []
        for q in range(1, rings):
            s = 1 - q / rings
            levels.append(list(range(len(V), len(V) + nr)))
            V += [np.array([s * p[0], s * p[1], z[k_level]]) for p in ring]
        centre = len(V)
        V.append(np.array([0, 0, z[k_level]]))
        outer = [idx(j, k_level) for j in range(nr)]
        chain = [outer] + levels
        tris = []
        for a_, b_ in zip(chain[:-1], chain[1:]):
            for j in range(nr):
                tris += [(a_[j], a_[(j + 1) % nr], b_[(j + 1) % nr]), (a_[j], b_[(j + 1) % nr], b_[j])]
        last = chain[-1]
        tris += [(last[j], last[(j + 1) % nr], centre) for j in range(nr)]
        if top:
            F += tris
        else:
            F += [t_[::-1] for t_ in tris]
    cap(nz, True)
    cap(0, False)
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    top = [idx(j, nz) for j in range(nr)]
    bot = [idx(j, 0) for j in range(nr)]
    cut = [(top[j], top[j + 1]) for j in range(nr - 1)] + [(bot[j], bot[j + 1]) for j in range(nr - 1)]
    cut += [(idx(0, k), idx(0, k + 1)) for k in range(nz)]
    return V, F, cut


def square_torus(n=12, R=3.0, a=1.0, sub=2):
    """Genus-1 torus with a square cross-section (side 2a) swept along a regular n-gon of radius R;
    every face planar, corners have angle defect ±2π/n. Returns (V, F, cut pairs): the four corner
    circles plus one meridian (every seam vertex on the cut; the result is four disks)."""
    # cross-section polyline: square corners subdivided, counter-clockwise in (radial, z)
    corners = np.array([(R + a, -a), (R + a, a), (R - a, a), (R - a, -a)])
    sec = np.vstack([corners[i] + (corners[(i + 1) % 4] - corners[i]) * s / sub for i in range(4) for s in range(sub)])
    ns = len(sec)
    t = 2 * np.pi * np.arange(n) / n
    # on the polygon sweep, radial offsets scale so that faces stay planar (prism-like sweep)
    V = np.array([(sec[q, 0] * np.cos(tt), sec[q, 0] * np.sin(tt), sec[q, 1]) for tt in t for q in range(ns)])
    idx = lambda j, q: (j % n) * ns + (q % ns)
    F = _grid_faces(n, ns, idx)
    from pipeline.geometry.core.quantities import face_normals
    c = V[F].mean(axis=1)
    ax = c.copy()
    ax[:, :2] *= R / np.linalg.norm(c[:, :2], axis=1, keepdims=True)
    ax[:, 2] = 0
    if np.sum(np.einsum("ij,ij->i", face_normals(V, F), c - ax)) < 0:
        F = F[:, ::-1].copy()
    cut = [(idx(j, q * sub), idx(j + 1, q * sub)) for q in range(4) for j in range(n)]
    cut += [(idx(0, q), idx(0, q + 1)) for q in range(ns)]
    return V, F, cut


def flat_disk(n=300, seed=0):
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * np.arange(40) / 40
    pts = np.vstack([np.stack([np.cos(ang), np.sin(ang)], 1), rng.uniform(-0.7, 0.7, (n, 2))])
    pts = pts[np.linalg.norm(pts, axis=1) <= 1.0 + 1e-12]
    tri = Delaunay(pts).simplices
    P = pts[tri]
    d1, d2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    s = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    tri[s < 0] = tri[s < 0][:, ::-1]
    return pts, tri.astype(np.int64)


def isometry_errors(V, F, uv):
    A3 = face_areas(V, F)
    Auv = signed_uv_areas(uv, F)
    s1, s2 = triangle_stretch(V, F, uv)
    return np.abs(np.log(np.abs(Auv) / A3)).max(), np.maximum(s1, 1 / s2).max(), int((Auv <= 0).sum())


# --------------------------------------------------------------------------- tests


def test_split_vertices_cylinder_is_disk():
    V, F, _ = cut_cylinder()
    # weld the cut copy and cut again with split_vertices: same topology
    Vc, Fc, src = cut_cylinder()
    Fw = src[Fc]
    E, fe = unique_edges(Fw)
    mask = (E[:, 1] == E[:, 0] + 1) & (E[:, 1] <= 6)  # the generator θ = 0 (vertices 0..nz)
    F2, parent = split_vertices(Fw, mask, E, fe)
    assert euler_characteristic(F2).tolist() == [1] and len(boundary_loops(F2)) == 1
    assert len(parent) == len(Vc)


@pytest.mark.parametrize("shape", ["cylinder", "cone", "prism", "torus"])
def test_bff_isometric_on_developable_pieces(shape):
    if shape == "cylinder":
        V, F, src = cut_cylinder()
    elif shape == "cone":
        V, F, src = cut_cone(cone_rays(), np.linspace(0.2, 1.5, 6))
    elif shape == "prism":
        V, F, src = apply_cut(*capped_prism())
    else:
        V, F, src = apply_cut(*square_torus())
    uv, info = bff_flatten(V, F, src)
    assert np.allclose(info["turning"], 2 * np.pi, atol=1e-9)
    dA, stretch, flipped = isometry_errors(V, F, uv)
    assert dA <= 1e-4 and stretch <= 1.0001 and flipped == 0, (dA, stretch, flipped)
    mm = glue_mismatch(uv, info["layout"])
    assert len(mm) > 0 and mm.max() <= 1e-9
    assert info["closure"] < 1e-12


def test_bff_flat_disk_rigid_motion():
    P, F = flat_disk()
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    V = np.c_[P, np.zeros(len(P))] @ Q.T * 2.5 + [1, 2, 3]
    uv, info = bff_flatten(V, F)
    target = 2.5 * P
    # best rigid motion (Procrustes, no reflection)
    a, b = uv - uv.mean(0), target - target.mean(0)
    U, _, Wt = np.linalg.svd(a.T @ b)
    D = np.diag([1, np.sign(np.linalg.det(U @ Wt))])
    Rm = U @ D @ Wt
    err = np.linalg.norm(a @ Rm - b, axis=1).max()
    assert np.linalg.det(Rm) > 0 and err < 1e-9 * 2.5, err


def test_bff_curved_piece_closes_and_glues():
    """A non-developable cut piece: Σk̃ = 2π, the curve closes, glued copies share lengths ≤ 1e-9."""
    V, F, src = cut_cone(cone_rays(k=24, wave=0.15), np.linspace(0.2, 1.5, 6))
    rng = np.random.default_rng(0)
    V = V + 0.02 * rng.standard_normal(V.shape) * (np.arange(len(V)) > 0)[:, None]
    V[src != np.arange(len(V))] = V[src[src != np.arange(len(V))]]
    uv, info = bff_flatten(V, F, src)
    assert np.allclose(info["turning"], 2 * np.pi, atol=1e-9)
    assert glue_mismatch(uv, info["layout"]).max() <= 1e-9
    assert (signed_uv_areas(uv, F) > 0).all()


def test_lscm_baseline():
    V, F, src = cut_cylinder()
    uv, _ = lscm_flatten(V, F, src)
    dA, stretch, flipped = isometry_errors(V, F, uv)
    assert flipped == 0 and dA < 1e-6 and stretch < 1 + 1e-6
    V, F, src = cut_cone(cone_rays(k=24, wave=0.1), np.linspace(0.2, 1.5, 6))
    uv, _ = lscm_flatten(V, F, src)
    assert (signed_uv_areas(uv, F) > 0).all()


def test_overlap_detection_and_split():
    # an excess cone: apex angle sum > 2π, its net (a sector of more than 2π) overlaps itself
    V, F, src = cut_cone(cone_rays(k=48, half_angle=1.2, wave=0.6, waves=4), np.linspace(0.3, 2.0, 8))
    uv, info = bff_flatten(V, F, src)
    lay = info["layout"]
    ov = piece_overlap(uv, F, lay.loops[0])
    assert ov["overlap_area"] > 0.01 * ov["area"] and len(ov["witness"]) > 0
    from pipeline.geometry.parameterization.overlap import faces_containing
    hit = faces_containing(uv, F, ov["witness"][0])
    assert len(hit) >= 2
    side = split_piece(V, F, np.arange(len(F)), (hit[0], hit[-1]), min_faces=20)
    assert side is not None


def test_flat_disk_no_overlap():
    P, F = flat_disk()
    V = np.c_[P, np.zeros(len(P))]
    uv, info = bff_flatten(V, F)
    ov = piece_overlap(uv, F, info["layout"].loops[0])
    assert ov["overlap_area"] == 0 and len(ov["flipped"]) == 0


def test_clamp_turning_keeps_total_and_bound():
    from pipeline.geometry.parameterization.bff import clamp_turning

    rng = np.random.default_rng(1)
    k = rng.uniform(-0.5, 0.8, 40)
    k[[3, 17]] = [-4.2, -4.0]
    k += (2 * np.pi - k.sum()) / len(k)
    loop = np.arange(40)
    out, n = clamp_turning(k, [loop], -np.pi)
    assert n >= 2 and out.min() >= -np.pi - 1e-12 and np.isclose(out.sum(), 2 * np.pi)
    assert np.allclose(out[25:38], k[25:38])  # far from the clamped vertices nothing changes


def test_overlap_area_of_a_doubly_covered_sector():
    """A flat fan over 1.5 turns: the area covered twice is the half turn."""
    t = np.linspace(0, 3 * np.pi, 61)
    uv = np.vstack([[0, 0], np.stack([np.cos(t), np.sin(t)], 1)])
    F = np.array([(0, i, i + 1) for i in range(1, 61)])
    loop = np.arange(62)
    ov = piece_overlap(uv, F, loop)
    wedge = 0.5 * np.sin(t[1] - t[0])  # one triangle
    assert np.isclose(ov["overlap_area"], 20 * wedge, rtol=1e-9) and len(ov["flipped"]) == 0


# --------------------------------------------------------------------------- helpers made fast


def test_triangle_stretch_closed_form_matches_svd():
    rng = np.random.default_rng(5)
    V = rng.standard_normal((200, 3))
    F = rng.integers(0, 200, (400, 3))
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    uv = rng.standard_normal((200, 2))
    uv[F[0, 2]] = uv[F[0, 0]] + 1e-7 * (uv[F[0, 1]] - uv[F[0, 0]])   # a nearly degenerate image
    s1, s2 = triangle_stretch(V, F, uv)
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    ex = e1 / np.linalg.norm(e1, axis=1)[:, None]
    ny = e2 - np.einsum("ij,ij->i", e2, ex)[:, None] * ex
    ey = ny / np.linalg.norm(ny, axis=1)[:, None]
    P = np.zeros((len(F), 2, 2))
    P[:, 0, 0], P[:, 0, 1] = np.linalg.norm(e1, axis=1), np.einsum("ij,ij->i", e2, ex)
    P[:, 1, 1] = np.einsum("ij,ij->i", e2, ey)
    Q = np.stack([uv[F[:, 1]] - uv[F[:, 0]], uv[F[:, 2]] - uv[F[:, 0]]], axis=2)
    ref = np.linalg.svd(Q @ np.linalg.inv(P), compute_uv=False)
    assert np.allclose(s1, ref[:, 0], rtol=1e-10) and np.allclose(s2, ref[:, 1], rtol=1e-6)
    assert (s1 >= s2).all()


@pytest.mark.parametrize("angle", [1e-6, 1e-8, 1e-9])  # below ~1e-11 the coordinates themselves hold no height
def test_triangle_stretch_of_a_needle_laid_out_isometrically_is_one(angle):
    """A needle (one angle far below 1e-8 rad, as the develop stage leaves on a dragon scan) copied
    congruently into the plane, rotated, has stretch 1: its height comes from the cross product, not
    from sqrt(|e2|² − p01²), which cancels to 0 and made the stretch NaN (and the flatten stage took a
    piece with a NaN stretch for one within the limit)."""
    from pipeline.geometry.parameterization.overlap import face_stretch

    rng = np.random.default_rng(1)
    R = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    a, b = 0.0058, 0.0058 * (1 + 1e-9)
    tri = np.array([[0.0, 0], [a, 0], [b * np.cos(angle), b * np.sin(angle)]])
    V = np.c_[tri, np.zeros(3)] @ R.T + [0.3, -0.2, 0.1]
    c, s = np.cos(0.7), np.sin(0.7)
    uv = tri @ np.array([[c, s], [-s, c]]) + [2.0, 1.0]
    F = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]])
    st = face_stretch(V, F, uv)
    assert np.all(np.isfinite(st)) and np.all(np.abs(st - 1) < 1e-3), st


def test_winding_numbers_match_the_angle_sum():
    from pipeline.geometry.parameterization.overlap import winding_numbers

    t = np.linspace(0, 4 * np.pi, 300, endpoint=False)          # a curve winding twice, with loops
    ring = np.c_[np.cos(t) * (1 + 0.4 * np.sin(3 * t)), np.sin(t) * (1 + 0.4 * np.sin(3 * t))]
    pts = np.random.default_rng(2).uniform(-1.6, 1.6, (700, 2))
    d0, d1 = ring[None] - pts[:, None], np.roll(ring, -1, axis=0)[None] - pts[:, None]
    ang = np.arctan2(d0[..., 0] * d1[..., 1] - d0[..., 1] * d1[..., 0], np.einsum("qki,qki->qk", d0, d1))
    ref = np.rint(ang.sum(axis=1) / (2 * np.pi)).astype(int)
    w = winding_numbers(pts, ring, chunk=64)
    assert np.array_equal(w, ref) and set(np.unique(ref)) >= {0, 2}


def test_cut_mesh_loops_and_components_agree_with_independent_routines():
    """On cut meshes (many loops): the vectorised boundary loops equal the vertex-by-vertex walk, and the
    components equal those of the bipartite face-vertex graph, numbered by their smallest face."""
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    from pipeline.geometry.core.topology import (_loops_by_pointer_jumping, _walk_boundary, boundary_edges,
                                                 connected_components)

    for V, F, _ in (apply_cut(*square_torus()), apply_cut(*capped_prism()), cut_cylinder()):
        n, m = len(V), len(F)
        G = sp.coo_matrix((np.ones(3 * m), (np.repeat(np.arange(m), 3), F.ravel())), shape=(m, n)).tocsr()
        _, lab = csgraph.connected_components(sp.bmat([[None, G], [G.T, None]]), directed=False)
        first = {}
        for f, c in enumerate(lab[:m]):
            first.setdefault(c, f)
        rank = {c: i for i, c in enumerate(sorted(first, key=first.get))}
        count, vl, fl = connected_components(F, n)
        assert count == len(rank) and np.array_equal(fl, [rank[c] for c in lab[:m]])
        assert np.array_equal(vl, [rank[c] for c in lab[m:]])
        B = boundary_edges(F)
        key = lambda L: int(L[0])  # noqa: E731
        fast, walk = sorted(_loops_by_pointer_jumping(B), key=key), sorted(_walk_boundary(B), key=key)
        assert len(fast) == len(walk) >= 1 and all(np.array_equal(x, y) for x, y in zip(fast, walk))


# --------------------------------------------------------------------------- fixed glued lengths, CutState


def test_bff_fixed_lengths_are_kept_and_the_curve_closes():
    """Lengths given for some boundary edges come out exactly; the closure projection moves the rest."""
    V, F, src = cut_cone(cone_rays(k=24, wave=0.15), np.linspace(0.2, 1.5, 6))
    rng = np.random.default_rng(0)
    V = V + 0.02 * rng.standard_normal(V.shape) * (np.arange(len(V)) > 0)[:, None]
    V[src != np.arange(len(V))] = V[src[src != np.arange(len(V))]]
    from pipeline.geometry.parameterization.pieces import piece_layout

    lay = piece_layout(F, len(V), None)               # no glue: every edge its own length
    e = lay.bedges
    l3 = np.linalg.norm(V[e[:, 1]] - V[e[:, 0]], axis=1)
    fixed = np.full(len(e), np.nan)
    fixed[::3] = l3[::3] * 1.01
    uv, info = bff_flatten(V, F, layout=lay, fixed_lengths=fixed)
    l2 = np.linalg.norm(uv[e[:, 1]] - uv[e[:, 0]], axis=1)
    assert np.allclose(l2[::3], fixed[::3], rtol=1e-12)
    assert info["closure"] < 1e-12 and (signed_uv_areas(uv, F) > 0).all()


def _three_piece_cylinder(noise=0.0):
    """A cylinder (vertices moved by ``noise``: not developable, the joint closure then changes glued
    lengths) cut along three generators into three glued pieces (a CutState over it)."""
    from pipeline.geometry.parameterization.flatstate import CutState

    nt, nz = 24, 6
    V, F, src = cut_cylinder(nt=nt, nz=nz)
    V = V + noise * np.random.default_rng(4).standard_normal(V.shape)
    W = src[F]                                       # the closed tube
    idx = lambda j, k: (j % nt) * (nz + 1) + k       # noqa: E731
    pairs = [(idx(j, k), idx(j, k + 1)) for j in (0, 8, 16) for k in range(nz)]
    Vc, Fc, s = apply_cut(V[: nt * (nz + 1)], W, pairs)
    return CutState(Vc, Fc, s)


def test_cut_state_resolves_only_the_changed_piece():
    from pipeline.geometry.parameterization.pieces import piece_layout

    st = _three_piece_cylinder(noise=0.03)
    lay = st.solve()
    assert lay.n_pieces == 3 and st.solved_faces == len(st.F)
    before = st.uv[st.F].copy()
    # a slit into piece 0 from its boundary: two edges along the middle row
    p0 = np.flatnonzero(lay.piece == 0)
    ring = lay.loops[0]
    bd = set(ring.tolist())
    Fp = st.F[p0]
    E, fe = unique_edges(st.F)
    inner = [tuple(x) for x in E.tolist() if (x[0] in bd) != (x[1] in bd) and np.isin(x, Fp).all()]
    st.split(np.isin(E[:, 0] * len(st.origin) + E[:, 1], [inner[0][0] * len(st.origin) + inner[0][1]]), E, fe)
    n_before = st.solved_faces
    lay = st.solve()
    changed = lay.piece[p0[0]]
    assert st.solved_faces - n_before == int((lay.piece == changed).sum())          # only that piece
    other = lay.piece != changed
    assert np.array_equal(st.uv[st.F][other], before[other])                       # bit for bit
    lay = piece_layout(st.F, len(st.origin), st.src)
    assert glue_mismatch(st.uv, lay).max() <= 1e-12
    e = lay.bedges
    assert np.abs(np.linalg.norm(st.uv[e[:, 1]] - st.uv[e[:, 0]], axis=1)
                  / np.linalg.norm(st.V[e[:, 1]] - st.V[e[:, 0]], axis=1) - 1).max() > 1e-6   # lengths did move
    assert (signed_uv_areas(st.uv, st.F) > 0).all()


def test_cut_state_extract_and_splice_round_trip():
    """Re-solving two of three pieces with the glued lengths to the third fixed reproduces the joint
    BFF solution there (same KKT point), up to a rigid motion; the third piece is not touched."""
    st = _three_piece_cylinder(noise=0.03)
    lay = st.solve()
    before = st.uv[st.F].copy()
    region = np.isin(lay.piece, [0, 1])
    sub = st.extract(region)
    assert sub.layout.n_pieces == 2 and len(sub.outer_keys) > 0          # edges glued to piece 2
    sub.dirty[:] = True                                                  # re-solve both inside
    sub.solve()
    st.splice(sub)
    assert st.layout.n_pieces == 3
    assert np.array_equal(st.uv[st.F][~region], before[~region])         # piece 2 untouched
    after = st.uv[st.F]
    edge = lambda X: np.linalg.norm(X[:, [1, 2, 0]] - X, axis=2)  # noqa: E731  (same shape up to a rigid motion)
    assert np.allclose(edge(after[region]), edge(before[region]), atol=1e-9)
    assert glue_mismatch(st.uv, st.layout).max() <= 1e-12
    assert (signed_uv_areas(st.uv, st.F) > 0).all()
