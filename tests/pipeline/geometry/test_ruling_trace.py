"""Traced rulings (pipeline.geometry.rulings.tracing): the field, the tracer and the constant-normal
refinement, on irregularly triangulated exact developables."""

import numpy as np

from pipeline.geometry.rulings import tracing as RT
from tests import ruled_meshes as rm

APEX = np.array([0.0, 0.0, 3.0])


def chords(fwd, bwd, n):
    """Per seed: the chord of the joined traces (backward reversed, then forward) and its length."""
    out = []
    for t in range(n):
        P = np.vstack([bwd.polyline(t)[::-1], fwd.polyline(t)[1:]])
        out.append((P[0], P[-1]))
    a, b = np.array(out).transpose(1, 0, 2)
    return a, b


def angle_to(u, v):
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.abs(np.sum(u * v, axis=-1)), 0, 1)))


def test_field_is_exact_on_a_ruling_aligned_cylinder():
    """On a cylinder whose faces contain its generators every face normal is ⊥ z, so the smallest
    eigenvector of the normal tensor is z at every face, and the normals lie on one great circle."""
    V, F = rm.cylinder(k=24, rows=4)
    fld = RT.face_ruling_field(V, F, smoothing=2)
    assert np.allclose(np.abs(fld.direction[:, 2]), 1.0, atol=1e-12)
    assert np.all(fld.spread > 0.05) and np.all(fld.anisotropy < 1e-6)


def test_tensor_matches_a_direct_sum():
    V, F = rm.random_cone(20, 8)
    T = RT.vertex_normal_tensors(V, F)
    from pipeline.geometry.core.quantities import corner_angles, face_normals
    N, th = face_normals(V, F), corner_angles(V, F)
    v = int(F[len(F) // 2, 0])
    fs, cs = np.nonzero(F == v)
    want = sum(th[f, c] * np.outer(N[f], N[f]) for f, c in zip(fs, cs)) / th[fs, cs].sum()
    assert np.allclose(T[v], want, atol=1e-14)


def test_straightest_geodesic_on_a_cylinder_is_a_helix():
    """Unfolding across edges keeps the heading straight in the development: a geodesic leaving at
    angle α from the generators climbs ``R cot α`` per radian on the irregular cylinder."""
    V, F = rm.random_cylinder(80, 32)
    fr = RT.MeshFrame.of(V, F)
    seeds = np.arange(0, len(F), 97)
    tang = np.cross(fr.N[seeds], [0.0, 0.0, 1.0])
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    alpha = 0.5
    d0 = np.cos(alpha) * np.array([0.0, 0.0, 1.0]) + np.sin(alpha) * tang
    sl = RT.trace_streamlines(fr, None, np.ones(len(F), bool), seeds, np.full((len(seeds), 3), 1 / 3), d0)
    for t in range(len(seeds)):
        P = sl.polyline(t)
        if len(P) < 10:
            continue
        th = np.unwrap(np.arctan2(P[:, 1], P[:, 0]))
        slope = np.polyfit(th, P[:, 2], 1)[0]
        assert abs(abs(slope) * np.tan(alpha) - 1) < 0.015   # the inscribed mesh's own defects deflect a little
    assert np.all(sl.reason == 0)        # every trace ran until the mesh boundary


def test_tracer_segments_lie_in_their_faces():
    V, F = rm.random_cone(40, 16)
    fr = RT.MeshFrame.of(V, F)
    fld = RT.face_ruling_field(V, F)
    seeds = np.arange(0, len(F), 11)
    sl = RT.trace_streamlines(fr, fld.direction, np.ones(len(F), bool), seeds, np.full((len(seeds), 3), 1 / 3),
                              fld.direction[seeds])
    tid, faces, length, mid, M = RT.segment_table(sl, len(seeds))
    assert len(faces) == len(tid) and np.all(length >= 0)
    b = 1.0 + np.einsum("tij,tij->ti", fr.G[faces], M[:, None, :] - fr.X[faces])
    assert b.min() > -1e-9 and np.allclose(b.sum(axis=1), 1.0)          # midpoints inside their faces
    off = np.abs(np.einsum("ij,ij->i", M - fr.X[faces, 0], fr.N[faces]))
    assert off.max() < 1e-12


def test_constant_normal_rulings_beat_the_one_ring_field():
    """On an irregular cylinder the one-ring field is off by degrees; the refined geodesics find the
    generators to a small fraction of a degree; on an irregular cone they pass through the apex."""
    V, F = rm.random_cylinder(80, 32)
    fr = RT.MeshFrame.of(V, F)
    fld = RT.face_ruling_field(V, F, smoothing=1)
    seeds = np.arange(0, len(F), 23)
    bary = np.full((len(seeds), 3), 1 / 3)
    raw = angle_to(fld.direction[seeds], [0.0, 0.0, 1.0])
    fwd, bwd, delta = RT.constant_normal_rulings(fr, seeds, bary, fld.direction[seeds], np.ones(len(F), bool), 10.0)
    a, b = chords(fwd, bwd, len(seeds))
    long = np.linalg.norm(b - a, axis=1) > 1.0
    err = angle_to(b - a, [0.0, 0.0, 1.0])[long]
    assert np.median(raw) > 1.0 and np.median(err) < 0.1 and np.percentile(err, 90) < 0.3
    assert np.median(err) < np.median(raw) / 10

    V, F = rm.random_cone(80, 32)
    fr = RT.MeshFrame.of(V, F)
    fld = RT.face_ruling_field(V, F, smoothing=1)
    seeds = np.arange(0, len(F), 23)
    fwd, bwd, _ = RT.constant_normal_rulings(fr, seeds, np.full((len(seeds), 3), 1 / 3), fld.direction[seeds],
                                             np.ones(len(F), bool), 10.0)
    a, b = chords(fwd, bwd, len(seeds))
    u = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    miss = np.linalg.norm(np.cross(APEX - a, u), axis=1)      # distance of each ruling line to the apex
    assert np.median(miss) < 5e-3 and miss.max() < 0.05


def test_constant_normal_field_is_the_one_ring_field_turned_to_the_true_rulings():
    """Per face, on the irregular tangent developable (rulings fan out, the bend fades along them) the
    one-ring field is off by a median of over 10°; turned to the constant-normal ruling through each
    centroid it is within 1.5° (median), and under rigid motion it moves with the mesh.  Faces below
    ``min_spread`` keep the one-ring direction, and spread and anisotropy are the one-ring field's."""
    V, F = rm.random_developable("tangent")
    true = rm.developable_ruling("tangent", V[F].mean(axis=1))
    ring = RT.face_ruling_field(V, F, smoothing=2)
    fld = RT.constant_normal_field(V, F, smoothing=2)
    assert np.median(angle_to(ring.direction, true)) > 10.0
    assert np.median(angle_to(fld.direction, true)) < 1.5 and np.percentile(angle_to(fld.direction, true), 90) < 3.0
    assert np.array_equal(fld.spread, ring.spread) and np.array_equal(fld.anisotropy, ring.anisotropy)
    Q, _ = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    moved = RT.constant_normal_field(V @ Q.T + [1.0, -2.0, 0.5], F, smoothing=2)
    assert np.allclose(np.abs(np.sum(moved.direction * (fld.direction @ Q.T), axis=1)), 1.0, atol=1e-6)
    half = np.median(ring.spread)
    part = RT.constant_normal_field(V, F, smoothing=2, min_spread=half)
    low = ring.spread < half
    assert np.array_equal(part.direction[low], ring.direction[low])
    assert np.allclose(part.direction[~low], fld.direction[~low])


def test_normal_trend_is_zero_along_a_ruling_and_signed_across():
    V, F = rm.cylinder(k=48, rows=8)
    fr = RT.MeshFrame.of(V, F)
    f = np.array([5])
    bary = np.full((1, 3), 1 / 3)
    z = np.array([[0.0, 0.0, 1.0]])
    c = np.cross(fr.N[f], z)
    trend = []
    for tilt in (-0.2, 0.0, 0.2):
        d = np.cos(tilt) * z + np.sin(tilt) * c
        fwd = RT.trace_streamlines(fr, None, np.ones(len(F), bool), f, bary, d)
        bwd = RT.trace_streamlines(fr, None, np.ones(len(F), bool), f, bary, -d)
        trend.append(RT.normal_trend(fr, fwd, bwd, c / np.linalg.norm(c))[0])
    assert abs(trend[1]) < 1e-9 and trend[0] * trend[2] < 0


def test_traces_are_independent_so_seed_sets_can_be_traced_together():
    """Tracing two seed sets in one call and splitting the result gives each set's own traces exactly
    (what constant_normal_rulings relies on to trace both directions at once), reasons and end faces
    included, on an irregular cone where the traces stop at different steps."""
    V, F = rm.random_cone(40, 16)
    fr = RT.MeshFrame.of(V, F)
    allowed = np.ones(len(F), bool)
    allowed[::7] = False                 # some traces stop early on a face outside
    rng = np.random.default_rng(3)
    s1, s2 = np.arange(1, len(F), 13), np.arange(5, len(F), 29)
    b1, b2 = rng.dirichlet(np.ones(3), len(s1)), rng.dirichlet(np.ones(3), len(s2))
    d1, d2 = rng.normal(size=(len(s1), 3)), rng.normal(size=(len(s2), 3))
    d1 -= np.einsum("ij,ij->i", d1, fr.N[s1])[:, None] * fr.N[s1]
    d2 -= np.einsum("ij,ij->i", d2, fr.N[s2])[:, None] * fr.N[s2]
    both = RT.trace_streamlines(fr, None, allowed, np.concatenate([s1, s2]), np.vstack([b1, b2]), np.vstack([d1, d2]))
    first, second = both.split(len(s1))
    for got, (s, b, d) in ((first, (s1, b1, d1)), (second, (s2, b2, d2))):
        want = RT.trace_streamlines(fr, None, allowed, s, b, d)
        for name in ("ptr", "points", "faces", "reason", "end_face"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), name
    assert len(set(np.diff(both.ptr))) > 3                          # traces of many different lengths


def test_compiled_tracer_matches_the_numpy_reference():
    """The compiled per-trace loop against the per-step numpy tracer it replaced
    (tests/pipeline/geometry/streamlines_reference.py): the same faces crossed, stop reasons, end faces
    and points (to rounding), for geodesics and for field streamlines, on an irregular cone whose allowed
    faces have holes so every stop reason occurs."""
    from tests.pipeline.geometry.streamlines_reference import trace_streamlines_numpy

    V, F = rm.random_cone(60, 24)
    fr = RT.MeshFrame.of(V, F)
    fld = RT.face_ruling_field(V, F, smoothing=1)
    rng = np.random.default_rng(5)
    allowed = rng.random(len(F)) > 0.03
    seeds = rng.choice(np.flatnonzero(allowed), 120, replace=False)
    bary = rng.dirichlet(np.ones(3), len(seeds))
    d = rng.normal(size=(len(seeds), 3))
    d -= np.einsum("ij,ij->i", d, fr.N[seeds])[:, None] * fr.N[seeds]
    reasons = set()
    for field, kw in ((None, {}), (fld.direction, {}), (fld.direction, {"max_length": 0.5}),
                      (None, {"max_steps": 7})):
        got = RT.trace_streamlines(fr, field, allowed, seeds, bary, d, **kw)
        want = trace_streamlines_numpy(fr, field, allowed, seeds, bary, d, **kw)
        assert np.array_equal(got.ptr, want.ptr) and np.array_equal(got.faces, want.faces)
        assert np.array_equal(got.reason, want.reason) and np.array_equal(got.end_face, want.end_face)
        assert np.allclose(got.points, want.points, rtol=0, atol=1e-12)
        reasons |= set(got.reason.tolist())
    assert reasons == {0, 1, 2, 3}


def _cone_disk(rings=8, per_ring=12, slope=0.6, seed=0):
    """A disk of jittered rings lifted to a cone z = slope·r: the centre vertex is a cone point
    (angle defect 2π(1 − 1/√(1+slope²)) in the limit), every other vertex lies on a developable."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    pts = [np.zeros(2)]
    for i in range(1, rings + 1):
        n = per_ring * i
        t = 2 * np.pi * (np.arange(n) + rng.uniform(-0.25, 0.25, n)) / n
        r = i * (1 + rng.uniform(-0.08, 0.08, n)) if i < rings else np.full(n, float(i))
        pts += list(np.stack([r * np.cos(t), r * np.sin(t)], 1))
    P = np.array(pts)
    F = Delaunay(P).simplices
    z = slope * np.linalg.norm(P, axis=1)
    V = np.column_stack([P, z])
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    F = np.where((N[:, 2] < 0)[:, None], F[:, [0, 2, 1]], F)
    return V, F


def test_concentrated_defect_keeps_cones_and_drops_the_noise_of_inscribed_triangles():
    """An irregular full cylinder (developable; its inscribed triangles carry a defect noise over 5e-3
    at many vertices) keeps almost none of it; a cone point in a disk keeps its whole defect, with its
    sign, and nothing else there comes near it; where a defect is kept it is the vertex's own."""
    from pipeline.geometry.core.quantities import angle_defect
    from pipeline.geometry.developable.defect import interior_vertex_mask

    V, F = rm.random_cylinder(80, 32, arc=2 * np.pi)
    K = angle_defect(V, F) * interior_vertex_mask(F, len(V))
    C = RT.concentrated_defect(F, K)
    noisy = np.abs(K) > 5e-3
    assert noisy.sum() > 300 and (np.abs(C) > 5e-3).sum() < 0.1 * noisy.sum()
    assert np.all((C == 0) | (C == K))
    V, F = _cone_disk()
    K = angle_defect(V, F) * interior_vertex_mask(F, len(V))
    C = RT.concentrated_defect(F, K)
    assert K[0] > 0.3 and C[0] == K[0]
    assert np.abs(C[1:]).max() < 0.01 * K[0]
    assert np.array_equal(RT.concentrated_defect(F, -K), -C)           # sign-blind test, sign kept
    # wider rings measure against more of the neighbourhood, and the same cone still stands out
    assert RT.concentrated_defect(F, K, rings=3)[0] == K[0]
