"""Patches of traced rulings: planar-quad strips for flank milling on approximately developable meshes.

Rulings come from :mod:`pipeline.geometry.rulings.tracing`.  :func:`trace_patches` seeds them along
transverse spines, cuts each to its straight part, trims the ends so the rails never run steeper
than a slope along the rulings, turns the rulings towards planar strips (:func:`coplanar_rulings`),
and keeps runs of consecutive rulings whose strips are planar (:func:`strip_normal_angle`) and on the
mesh (:func:`strip_mesh_distance`); spines are re-seeded in what is left uncovered.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.core.quantities import cross, face_areas, row_norms
from pipeline.geometry.core.topology import face_components
from pipeline.geometry.rulings.tracing import (MeshFrame, RulingField, barycentric_coordinates, constant_normal_rulings,
                                               trace_streamlines)


def strip_twist(q: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``(k-1,)`` sine of the angle by which ruling ``j+1`` leaves the plane of ruling ``j`` and the
    segment joining the seeds: ``det(ê_j, d_j, d_{j+1})`` with ``ê_j = (q_{j+1} − q_j)/|·|``.  Zero for
    every ``j`` iff consecutive rulings are coplanar: the strips are planar quads (a discrete
    developable, thesis §7.1)."""
    e = np.diff(q, axis=0)
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    return np.einsum("ij,ij->i", e, cross(d[:-1], d[1:]))


def coplanar_rulings(q: np.ndarray, d: np.ndarray, n: np.ndarray, length: np.ndarray,
                     stiffness: float = 10.0, max_turn: float = np.radians(5.0), iterations: int = 12) -> np.ndarray:
    """Turn the rulings ``q_j + s d_j`` (unit ``d`` in the tangent planes of normals ``n``, lengths
    ``length``) by angles ``δ_j`` about ``n_j`` so that consecutive rulings become coplanar, as little as
    possible: ``min Σ δ_j² + stiffness · Σ τ_j²`` with ``τ_j`` = :func:`strip_twist` × mean length / seed
    distance (≈ the angle between the strip's normals at its two rails, radians), by Gauss–Newton
    steps (tridiagonal normal equations, ``scipy.linalg.solve_banded``; projected onto the bounds).  The per-ruling estimates carry
    the mesh's noise; this trades it for planar strips, which is what a flank-milled (developable)
    surface needs.  ``|δ| <= max_turn``.  Returns the new unit directions."""
    from scipy.linalg import solve_banded

    k = len(q)
    if k < 2:
        return d
    c = cross(n, d)
    c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-300)
    gap = np.maximum(np.linalg.norm(np.diff(q, axis=0), axis=1), 1e-300)
    scale = np.sqrt(stiffness) * 0.5 * (length[:-1] + length[1:]) / gap

    e = np.diff(q, axis=0)
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)

    def dirs(x):
        return np.cos(x)[:, None] * d + np.sin(x)[:, None] * c

    x = np.zeros(k)
    for _ in range(iterations):
        # Gauss–Newton on r = [x; τ(x)], τ_j = scale_j ê_j · (d_j × d_{j+1}), ∂d/∂x = −sin x d̂ + cos x ĉ:
        # (I + TᵀT) Δ = −(x + Tᵀτ) with T bidiagonal, so the normal matrix is tridiagonal
        D = dirs(x)
        dD = -np.sin(x)[:, None] * d + np.cos(x)[:, None] * c
        tau = scale * np.einsum("ij,ij->i", e, cross(D[:-1], D[1:]))
        lo = scale * np.einsum("ij,ij->i", e, cross(dD[:-1], D[1:]))      # ∂τ_j/∂x_j
        up = scale * np.einsum("ij,ij->i", e, cross(D[:-1], dD[1:]))      # ∂τ_j/∂x_{j+1}
        diag = np.ones(k)
        diag[:-1] += lo * lo
        diag[1:] += up * up
        off = lo * up
        g = x.copy()
        g[:-1] += lo * tau
        g[1:] += up * tau
        ab = np.zeros((3, k))
        ab[0, 1:], ab[1], ab[2, :-1] = off, diag, off
        step = solve_banded((1, 1), ab, -g)
        x = np.clip(x + step, -max_turn, max_turn)
        if np.abs(step).max() < 1e-10:
            break
    return dirs(x)


def _arc(P: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])


def _at_arc(P: np.ndarray, s: np.ndarray, t) -> np.ndarray:
    """Points at arc parameters ``t`` on polyline ``P`` with arc parameters ``s`` (linear)."""
    return np.stack([np.interp(t, s, P[:, i]) for i in range(3)], axis=-1)


def lipschitz_envelope(x: np.ndarray, s: np.ndarray, slope: float, period: float | None = None) -> np.ndarray:
    """The largest ``y <= x`` with ``|y_j − y_k| <= slope·|s_j − s_k|``: ``y_j = min_k x_k + slope·|s_j − s_k|``
    (distances taken modulo ``period`` on a closed spine).  Used to trim ruling ends so the rails never
    run steeper than ``slope`` along the rulings (O(k²), k = rulings of one spine)."""
    D = np.abs(s[:, None] - s[None, :])
    if period:
        D = np.minimum(D, period - D)
    return (x[None, :] + slope * D).min(axis=1)


@dataclass
class TracedPatch:
    """One run of consecutive traced rulings: end points ``A``, ``B`` ``(k,3)`` (rail A on the right of
    the spine direction), the trimmed ruling polylines, their straightness error (max distance of the
    polyline to its chord), and whether the run closes on itself (a closed spine)."""

    A: np.ndarray
    B: np.ndarray
    polylines: list
    straightness: np.ndarray
    closed: bool = False


@dataclass
class TracedStrips:
    """Result of :func:`trace_patches`: the patches, per face the patch (-1: none) and the strip index
    within its patch (-1), the spines traced and counters."""

    patches: list
    face_patch: np.ndarray
    face_strip: np.ndarray
    spines: list
    stats: dict
    allowed: np.ndarray | None = None      # the faces tracing was allowed on (set by the caller)
    defect: np.ndarray | None = None       # per-vertex angle defect used for it (set by the caller)


def _spine(frame, ortho, free, start, spacing, max_length):
    """A transverse curve through the centroid of face ``start``: the streamline of the orthogonal field
    both ways within ``free``; ``(points, faces per segment, closed)``.  A spine that comes back within
    half a spacing of its start after at least three spacings is closed there."""
    b0 = np.full((2, 3), 1.0 / 3.0)
    d0 = np.stack([ortho[start], -ortho[start]])
    sl = trace_streamlines(frame, ortho, free, np.array([start, start]), b0, d0, max_turn=np.radians(45.0),
                           max_length=max_length)
    fwd, back = sl.polyline(0), sl.polyline(1)
    ff, fb = sl.crossed(0), sl.crossed(1)
    s = _arc(fwd)
    near = np.flatnonzero((np.linalg.norm(fwd - fwd[0], axis=1) < 0.5 * spacing) & (s > 3 * spacing))
    if len(near):
        k = near[0]
        P = np.vstack([fwd[:k], fwd[:1]])
        return P, np.concatenate([ff[:k - 1], [ff[k - 1]]]), True
    P = np.vstack([back[::-1], fwd[1:]])
    return P, np.concatenate([fb[::-1], ff]), False


def trace_patches(V, F, allowed: np.ndarray, field: RulingField, spacing: float, rail_slope: float = 1.0,
                  min_length: float | None = None, max_ruling_turn: float = np.radians(15.0),
                  straightness_rel: float = 0.02, assign_tol: float | None = None, min_rulings: int = 3,
                  max_spines: int | None = None, min_area: float | None = None, refine_rounds: int = 3,
                  coplanar_stiffness: float = 10.0, max_coplanar_turn: float = np.radians(5.0),
                  max_strip_twist: float = np.radians(2.0), max_strip_deviation: float | None = None,
                  spine_gap: float = 1.0, end_rulings: int = 0) -> TracedStrips:
    """Patches of traced rulings covering the ``allowed`` faces (module docstring).

    Repeat until the largest uncovered component of allowed faces is smaller than ``min_area``
    (default 4 spacing²), no face is left to start on, or ``max_spines`` spines were traced (None: no
    cap); no spine starts on a face whose centroid lies within ``spine_gap`` spacings of an earlier
    spine, nor twice on one face, so the loop ends after at most one spine per face:

    1. spine through the face nearest that component's centroid (:func:`_spine`);
    2. seeds every ``spacing`` of spine arc length; from each, the ruling both ways, oriented so that
       rail B lies on the left of the spine: the constant-normal geodesic of
       :func:`constant_normal_rulings` (``refine_rounds`` secant rounds), or with ``refine_rounds=0`` the
       streamline of the field;
    3. each ruling cut to its straight part (:func:`straight_extent`: within ``straightness_rel`` of its
       length from its chord), then the ends trimmed by :func:`lipschitz_envelope` (rails at most
       ``rail_slope`` along the rulings per unit of spine); rulings shorter than ``min_length``
       (default 2 spacings) are dropped;
    4. runs of consecutive rulings, split where the chords turn by more than ``max_ruling_turn`` or a
       rail steps backwards (crossing rulings); runs of at least ``min_rulings`` are patches;
    5. with ``coplanar_stiffness > 0``, the rulings of each run become straight lines through their
       seeds, turned (by at most ``max_coplanar_turn``) by :func:`coplanar_rulings` towards planar
       strips; runs are split again, also where a strip's normals at its two rails differ by more than
       ``max_strip_twist`` (:func:`strip_normal_angle`: such a strip cannot be flank milled) or whose
       quad leaves the mesh by more than ``max_strip_deviation`` (default a quarter spacing;
       :func:`strip_mesh_distance`: a strip bridging a seam or a bulge);
    6. each open patch gets up to ``end_rulings`` rulings more beyond each end, one at a time, where
       the same tests pass and the new strip lies on faces no earlier patch covers
       (:func:`with_end_rulings`);
    7. faces whose centroid lies within ``assign_tol`` (default half a spacing) of a patch's strip quads
       are covered by it (strip = nearest quad).
    """
    from scipy.spatial import cKDTree

    from pipeline.geometry.core.distance import closest_points_on_triangles

    V, F = np.asarray(V, float), np.asarray(F, np.int64)
    m = len(F)
    frame = MeshFrame.of(V, F)
    area = face_areas(V, F)
    cen = frame.X.mean(axis=1)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    ortho = cross(frame.N, field.direction)
    from pipeline.geometry.core.distance import MeshDistance

    mesh_distance = MeshDistance(V, F)
    max_strip_deviation = 0.25 * spacing if max_strip_deviation is None else max_strip_deviation
    min_length = 2.0 * spacing if min_length is None else min_length
    assign_tol = 0.5 * spacing if assign_tol is None else assign_tol
    min_area = 4.0 * spacing ** 2 if min_area is None else min_area
    face_patch = np.full(m, -1, dtype=np.int64)
    face_strip = np.full(m, -1, dtype=np.int64)
    no_start = np.zeros(m, dtype=bool)
    tree = cKDTree(cen)
    patches, spines = [], []
    stats = {"spines": 0, "rulings_traced": 0, "rulings_dropped_short": 0, "rulings_dropped_bent": 0,
             "strips_twisted": 0, "strips_off_surface": 0}
    for _ in (itertools.count() if max_spines is None else range(max_spines)):
        free = allowed & (face_patch < 0)
        startable = free & ~no_start
        if not startable.any():
            break
        _, lab = face_components(frame.adj, free)
        comp_area = np.bincount(lab[startable], weights=area[startable])
        c = int(np.argmax(comp_area))
        if comp_area[c] < min_area:
            break
        in_c = np.flatnonzero((lab == c) & startable)
        centre = (cen[in_c] * area[in_c, None]).sum(axis=0) / comp_area[c]
        start = int(in_c[np.argmin(np.linalg.norm(cen[in_c] - centre, axis=1))])
        P, Pf, closed = _spine(frame, ortho, free, start, spacing, 4.0 * diag)
        stats["spines"] += 1
        spines.append(P)
        new = []
        seeds = _seeds_on_spine(frame, field, P, Pf, closed, spacing)
        if seeds is not None:
            s_seed, fq, bq, d, o, period = seeds
            if refine_rounds:
                fwd, bwd, _ = constant_normal_rulings(frame, fq, bq, d, free, 2.0 * diag, rounds=refine_rounds)
            else:
                fwd = trace_streamlines(frame, field.direction, free, fq, bq, d, max_length=2.0 * diag)
                bwd = trace_streamlines(frame, field.direction, free, fq, bq, -d, max_length=2.0 * diag)
            k = len(fq)
            stats["rulings_traced"] += k
            # per ruling (k per spine, a few hundred at most): join the two halves, keep the straight part
            lines = [np.vstack([bwd.polyline(j)[::-1], fwd.polyline(j)[1:]]) for j in range(k)]
            seed_at = np.array([_arc(bwd.polyline(j))[-1] for j in range(k)])
            ext = np.array([straight_extent(lines[j], seed_at[j], straightness_rel, min_length) for j in range(k)])
            bent = (ext[:, 0] + ext[:, 1]) < min_length
            stats["rulings_dropped_bent"] += int(bent.sum())
            a_t = lipschitz_envelope(np.where(bent, 0.0, ext[:, 0]), s_seed, rail_slope, period)
            b_t = lipschitz_envelope(np.where(bent, 0.0, ext[:, 1]), s_seed, rail_slope, period)
            ok = ~bent & ((a_t + b_t) >= min_length)
            stats["rulings_dropped_short"] += int((~ok & ~bent).sum())
            polys = [_sub_polyline(lines[j], seed_at[j], a_t[j], b_t[j]) for j in range(k)]
            A = np.array([q[0] for q in polys])
            B = np.array([q[-1] for q in polys])
            straight = np.array([chord_deviation(q) for q in polys])
            link = _links(A, B, o, ok, max_ruling_turn, closed)
            if coplanar_stiffness:
                # each ruling: the chord of its traced (geodesic) part, turned about the chord's
                # midpoint towards planar strips; straightness: the geodesic's distance to that line
                mid, half = 0.5 * (A + B), 0.5 * np.linalg.norm(B - A, axis=1)
                u = (B - A) / np.maximum(2 * half, 1e-300)[:, None]
                n = np.einsum("ti,tij->tj", bq, frame.VN[frame.F[fq]])
                n -= np.einsum("ij,ij->i", n, u)[:, None] * u
                n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
                for r in _runs(link, ok, closed):
                    rr = np.unique(r) if closed and r[0] == r[-1] else np.asarray(r)
                    u[rr] = coplanar_rulings(mid[rr], u[rr], n[rr], 2 * half[rr], coplanar_stiffness,
                                             max_turn=max_coplanar_turn)
                A, B = mid - half[:, None] * u, mid + half[:, None] * u
                straight = np.array([line_distance(polys[j], mid[j], u[j]) for j in range(k)])
                polys = [np.stack([A[j], B[j]]) for j in range(k)]
                link = _links(A, B, o, ok, max_ruling_turn, closed)
            twist = strip_normal_angle(A, B, closed)
            stats["strips_twisted"] += int((link & (twist > max_strip_twist)).sum())
            link &= twist <= max_strip_twist
            off = link & (strip_mesh_distance(mesh_distance, A, B) > max_strip_deviation)
            stats["strips_off_surface"] += int(off.sum())
            link &= ~off
            for r in _runs(link, ok, closed):
                if len(set(r)) >= min_rulings:
                    new.append(TracedPatch(A=A[r], B=B[r], polylines=[polys[j] for j in r],
                                           straightness=straight[r], closed=r[0] == r[-1] and len(r) > 1))
        grown = None           # after the first round, only the ends that grew in the last one are tried
        for _ in range(end_rulings if new else 0):
            new, grown = with_end_rulings(new, mesh_distance, max_strip_twist, max_strip_deviation, min_length, free,
                                          grown)
            stats["end_rulings"] = stats.get("end_rulings", 0) + int(grown.sum())
            if not grown.any():
                break
        got = _assign_faces(new, cen, free, assign_tol, spacing, cKDTree, closest_points_on_triangles,
                            face_patch, face_strip, len(patches))
        patches.extend(new)
        # never start another spine within spine_gap spacings of this one (nor on its start face)
        near = tree.query_ball_point(P, r=spine_gap * spacing)
        no_start[np.unique(np.concatenate([np.asarray(x, np.int64) for x in near] + [[start]]))] = True
        stats["faces_covered"] = stats.get("faces_covered", 0) + got
    stats["patches"] = len(patches)
    return TracedStrips(patches=patches, face_patch=face_patch, face_strip=face_strip, spines=spines, stats=stats)


def _quad_distance_and_faces(mesh_distance, Q: np.ndarray, claimable: np.ndarray | None):
    """``(distance (s,), on_claimable (s,) bool)`` of the bilinear quads ``Q (s,4,3)``: the largest
    distance to the mesh of the 5 × 5 grid of :func:`quad_mesh_distance`, and whether the grid's 3 × 3
    inner points all lie nearest to faces where ``claimable (m,)`` is set (all True without it); one
    mesh query for both."""
    dist, face, inner = _quad_grid_query(mesh_distance, Q, 5)
    free = (np.asarray(claimable, bool)[face[:, inner]].all(axis=1) if claimable is not None
            else np.ones(len(Q), dtype=bool))
    return dist.max(axis=1), free


def extrapolated_end_rulings(runs: list, mesh_distance, max_twist: float, max_dev: float, min_length: float,
                             snap: bool = True, fractions=(1.0, 0.75, 0.5, 0.25),
                             ends: np.ndarray | None = None, claimable: np.ndarray | None = None) -> list:
    """``[(A, B, values), ...]``: each run of rulings ``A_j B_j`` (levels ``values``, at least two) with one
    ruling added beyond each end (of those ``ends (runs, 2) bool`` allows: first, last; None: all) where
    it fits: the end ruling moved away from its neighbour by the
    largest of ``fractions`` of their offset (both ends, and the level, extrapolated linearly), its ends
    snapped to the mesh (with ``snap``; without, as they are: the rulings of a plane stay parallel),
    kept if they were within ``max_dev`` and a quarter of the step of it (not beyond the mesh's
    boundary), the ruling at least ``min_length`` long, the new strip twists at most ``max_twist``
    and stays within ``max_dev`` of the mesh, (with ``snap``) the new ruling's midpoint is at least
    half its step from every ruling's already laid (where the two ends of a closed region's run meet),
    and (with ``claimable (m,) bool``) every point of a 3 × 3 grid inside the new strip lies nearest to
    a claimable face (not one another patch covers).

    The levels of a field whose spacing varies along the rulings (a fan) end a little inside the
    region: near its end rulings the level curves run out through the side and are no rulings.  The
    band this leaves (a spacing or so at each end) is what the extension covers.  All candidates of
    all runs are tested at once (one mesh query per kind)."""
    if not runs:
        return []
    f = np.asarray(fractions, float)
    nf = len(f)
    # per run and end: the end ruling's A, B, then its neighbour's (levels alike) -> candidates (runs, 2, nf)
    E = np.array([[[a[0], b[0], a[1], b[1]], [a[-1], b[-1], a[-2], b[-2]]] for a, b, _ in runs])
    L = np.array([[[v[0], v[1]], [v[-1], v[-2]]] for _, _, v in runs])
    cand = E[:, :, None, :2] + f[None, None, :, None, None] * (E[:, :, None, :2] - E[:, :, None, 2:])
    c = len(cand.reshape(-1, 2, 3))
    q, dq, _ = mesh_distance.query(np.concatenate([cand[..., 0, :].reshape(-1, 3), cand[..., 1, :].reshape(-1, 3)]))
    qa, qb, da, db = q[:c], q[c:], dq[:c], dq[c:]
    if not snap:
        qa, qb = cand[..., 0, :].reshape(-1, 3), cand[..., 1, :].reshape(-1, 3)
    A0 = np.broadcast_to(E[:, :, None, 0], cand[..., 0, :].shape).reshape(-1, 3)
    B0 = np.broadcast_to(E[:, :, None, 1], cand[..., 1, :].shape).reshape(-1, 3)
    # a snap is a correction of the linear extrapolation (second order in the step), not a move
    # back onto the mesh from beyond its boundary: at most a quarter of the step
    step = f[None, None, :, None] * np.linalg.norm(E[:, :, None, :2] - E[:, :, None, 2:], axis=-1)
    tol = np.minimum(max_dev, 0.25 * step).reshape(-1, 2)             # per end point: A, B
    ok = (da <= tol[:, 0]) & (db <= tol[:, 1]) & (np.linalg.norm(qb - qa, axis=1) >= min_length)
    if ends is not None:
        ok &= np.broadcast_to(np.asarray(ends, bool)[:, :, None], (len(runs), 2, nf)).ravel()
    # the costlier tests only on the candidates still in: twist, distance from the mesh, free faces
    i = np.flatnonzero(ok)
    # each candidate strip in patch order ((new, first) at the start, (last, new) at the end) as the
    # even strips of one interleaved sequence
    low = np.broadcast_to((np.arange(2) == 0)[None, :, None], (len(runs), 2, nf)).reshape(-1, 1)[i]
    seq_a = np.stack([np.where(low, qa[i], A0[i]), np.where(low, A0[i], qa[i])], 1).reshape(-1, 3)
    seq_b = np.stack([np.where(low, qb[i], B0[i]), np.where(low, B0[i], qb[i])], 1).reshape(-1, 3)
    if len(i):
        i = i[strip_normal_angle(seq_a, seq_b)[0::2] <= max_twist]
    if len(i):
        dist, free = _quad_distance_and_faces(mesh_distance, np.stack([qa[i], qb[i], B0[i], A0[i]], axis=1), claimable)
        i = i[(dist <= max_dev) & free]
    ok = np.zeros(len(ok), dtype=bool)
    ok[i] = True
    ok = ok.reshape(len(runs), 2, nf)
    pick = np.argmax(ok, axis=2)                      # the largest fraction that fits
    qa, qb = qa.reshape(len(runs), 2, nf, 3), qb.reshape(len(runs), 2, nf, 3)
    gap = 0.5 * f[pick] * np.linalg.norm(0.5 * (E[:, :, 0] + E[:, :, 1] - E[:, :, 2] - E[:, :, 3]), axis=-1)
    if snap:    # a new ruling keeps half its step from every ruling laid (a closed region's two ends meet)
        from scipy.spatial import cKDTree

        placed = [0.5 * (a + b) for a, b, _ in runs]
        tree = cKDTree(np.vstack(placed))
    added = []
    out = []
    for i, (a, b, v) in enumerate(runs):              # a loop over the runs (tens) to splice the ends in
        for end in (0, 1):
            if not ok[i, end].any():
                continue
            k = pick[i, end]
            mid = 0.5 * (qa[i, end, k] + qb[i, end, k])
            if snap and (tree.query_ball_point(mid, gap[i, end]) or
                         any(np.linalg.norm(mid - x) < gap[i, end] for x in added)):
                continue
            added.append(mid)
            val = L[i, end, 0] + f[k] * (L[i, end, 0] - L[i, end, 1])
            if end == 0:
                a, b, v = np.vstack([qa[i, 0, k], a]), np.vstack([qb[i, 0, k], b]), np.r_[val, v]
            else:
                a, b, v = np.vstack([a, qa[i, 1, k]]), np.vstack([b, qb[i, 1, k]]), np.r_[v, val]
        out.append((a, b, v))
    return out


def with_end_rulings(patches: list, mesh_distance, max_twist: float, max_dev: float, min_length: float,
                     claimable: np.ndarray, ends: np.ndarray | None = None) -> tuple[list, np.ndarray]:
    """``(patches, grown)``: the open :class:`TracedPatch` es of ``patches`` with one ruling more beyond
    each end (of those ``ends (p, 2) bool`` allows: first, last; None: all) where it fits
    (:func:`extrapolated_end_rulings`: a step out or the
    largest fraction of it that stays on the mesh, ends snapped, the new strip within ``max_twist`` and
    ``max_dev``, the ruling at least ``min_length``, half a step clear of every ruling of ``patches``,
    on ``claimable (m,)`` faces only); closed patches as they are.  ``grown (p, 2) bool``: the ends
    that got a ruling.  A traced patch ends where the next ruling failed a test (bent, twisted, off
    the mesh) or at the spine's end, so the band between its end ruling and that failure, up to a
    step wide, is what it adds; the new rulings are straight (their straightness 0)."""
    grown = np.zeros((len(patches), 2), dtype=bool)
    allowed = np.ones((len(patches), 2), dtype=bool) if ends is None else np.asarray(ends, bool)
    open_ = [i for i, p in enumerate(patches) if not p.closed and allowed[i].any()]
    if not open_:
        return patches, grown
    runs = [(patches[i].A, patches[i].B, np.arange(len(patches[i].A), dtype=float)) for i in open_]
    longer = extrapolated_end_rulings(runs, mesh_distance, max_twist, max_dev, min_length, claimable=claimable,
                                      ends=allowed[open_])
    out = list(patches)
    for i, (A, B, v) in zip(open_, longer):
        p = patches[i]
        before, after = int(v[0] < 0), int(v[-1] > len(p.A) - 1)
        grown[i] = before, after
        if not before + after:
            continue
        seg = [np.stack([a, b]) for a, b in zip(A, B)]
        out[i] = TracedPatch(A=A, B=B, polylines=seg[:before] + list(p.polylines) + seg[len(seg) - after:],
                             straightness=np.r_[np.zeros(before), p.straightness, np.zeros(after)], closed=False)
    return out, grown


def _seeds_on_spine(frame: MeshFrame, field: RulingField, P, Pf, closed: bool, spacing: float):
    """Seeds every ``spacing`` of arc length along spine ``P`` (centred on an open spine): ``(arc
    positions, faces, barycentric coordinates, ruling headings, spine tangents, period)``; the heading
    is the field oriented so that ``(tangent × heading) · N > 0`` (rail B on the left).  None if the
    spine is shorter than one spacing."""
    s = _arc(P)
    total = s[-1]
    if total < spacing or not len(Pf):
        return None
    nseed = int(total // spacing) + (0 if closed else 1)
    s_seed = (np.arange(nseed) * spacing if closed
              else 0.5 * (total - (nseed - 1) * spacing) + np.arange(nseed) * spacing)
    seg = np.clip(np.searchsorted(s, s_seed, side="right") - 1, 0, len(Pf) - 1)
    fq = Pf[seg]
    bq = barycentric_coordinates(frame, fq, _at_arc(P, s, s_seed))
    o = P[seg + 1] - P[seg]
    o /= np.maximum(np.linalg.norm(o, axis=1, keepdims=True), 1e-300)
    d = field.direction[fq]
    d = np.where((np.einsum("ij,ij->i", cross(o, d), frame.N[fq]) < 0)[:, None], -d, d)
    return s_seed, fq, bq, d, o, (total if closed else None)


def line_distance(Q: np.ndarray, p: np.ndarray, u: np.ndarray) -> float:
    """Max distance of the points ``Q`` to the line ``p + s u`` (unit ``u``)."""
    return float(np.linalg.norm(cross(Q - p, u), axis=1).max())


def chord_deviation(Q: np.ndarray) -> float:
    """Max distance of the polyline ``Q`` to its chord (first to last point): the straightness error."""
    c = Q[-1] - Q[0]
    ln = np.linalg.norm(c)
    if ln == 0:
        return 0.0
    return float(np.linalg.norm(cross(Q - Q[0], c / ln), axis=1).max())


def _sub_polyline(Q: np.ndarray, seed_at: float, a: float, b: float) -> np.ndarray:
    """The part of polyline ``Q`` from arc ``seed_at − a`` to ``seed_at + b`` (end points interpolated)."""
    s = _arc(Q) - seed_at
    keep = (s > -a) & (s < b)
    ends = _at_arc(Q, s, np.array([-a, b]))
    return np.vstack([ends[:1], Q[keep], ends[1:]])


def straight_extent(Q: np.ndarray, seed_at: float, rel: float, min_length: float, shrink: float = 0.85):
    """``(a, b)``: how far the ruling polyline ``Q`` (seed at arc ``seed_at``) may reach back and forward
    and stay within ``rel`` of its length from its chord.  The longer side is shortened by the factor
    ``shrink`` until it does (or the ruling is shorter than ``min_length``)."""
    a, b = seed_at, _arc(Q)[-1] - seed_at
    for _ in range(40):
        sub = _sub_polyline(Q, seed_at, a, b)
        if chord_deviation(sub) <= rel * (a + b) or a + b < min_length:
            break
        if a >= b:
            a *= shrink
        else:
            b *= shrink
    return a, b


def _links(A, B, o, ok, max_turn: float, closed: bool) -> np.ndarray:
    """``link[j]``: rulings ``j`` and ``j+1`` bound one strip — both kept, chords within ``max_turn`` of
    each other, and neither crosses the other's line: both ends of ruling ``j+1`` lie ahead of ruling
    ``j``'s line and both ends of ``j`` behind ``j+1``'s, ahead meaning along the spine tangent ``o``
    made perpendicular to the ruling.  (Ends that slide along the rulings — fanning rulings, trimmed
    ends — do not count as stepping back.)"""
    k = len(A)
    u = (B - A) / np.maximum(np.linalg.norm(B - A, axis=1, keepdims=True), 1e-300)
    nxt = (np.arange(k) + 1) % k
    w = o - np.einsum("ij,ij->i", o, u)[:, None] * u
    w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
    mid = 0.5 * (A + B)

    def ahead(P, j):       # signed distance of points P ahead of ruling j's line (across it, along w_j)
        return np.einsum("ij,ij->i", P - mid[j], w[j])

    j = np.arange(k)
    link = ok & ok[nxt] & (np.einsum("ij,ij->i", u, u[nxt]) >= np.cos(max_turn))
    link &= (ahead(A[nxt], j) > 0) & (ahead(B[nxt], j) > 0)
    link &= (ahead(A, nxt) < 0) & (ahead(B, nxt) < 0)
    if not closed:
        link[-1] = False
    return link


def strip_normal_angle(A: np.ndarray, B: np.ndarray, closed: bool = False, samples: int = 9) -> np.ndarray:
    """``(k,)`` how far the ruled (bilinear) strip S(s, v) = (1−v) A(s) + v B(s) between rulings ``j``
    and ``j+1`` twists: the largest angle between two of its normals at the corners (0 for a planar
    convex quad; π where the strip folds over — rulings crossing, or a reflex corner, where the rulings
    in between sweep back) and, at ``samples`` rulings r(s) = B(s) − A(s), s ∈ [0, 1], the angle
    between the normals at the ruling's two ends, ``a' × r(s)`` and ``b' × r(s)`` — the twist the
    milling stage measures on the surface (:func:`~pipeline.fabrication.ruled_surface.ruling_twist`);
    the corners alone can miss up to half of it.  A rail of zero length (a triangle: both rulings
    start at one point, a cone's apex or a vertex two edge rulings share) takes the other rail's
    tangent: the strip is then the flat triangle that tangent spans with the rulings, not a strip
    whose normal vanishes along one side.  The last entry wraps round to ruling 0 (used only when
    ``closed``)."""
    nxt = (np.arange(len(A)) + 1) % len(A)
    da, db = A[nxt] - A, B[nxt] - B
    r0, r1 = B - A, B[nxt] - A[nxt]
    size = np.maximum(row_norms(r0), row_norms(r1))
    point_a, point_b = row_norms(da) <= 1e-12 * size, row_norms(db) <= 1e-12 * size
    da = np.where(point_a[:, None], db, da)
    db = np.where(point_b[:, None], da, db)

    def angle(m, n):
        cos = np.einsum("...j,...j->...", m, n) / np.maximum(np.linalg.norm(m, axis=-1) * np.linalg.norm(n, axis=-1),
                                                            1e-300)
        return np.arccos(np.clip(cos, -1.0, 1.0))

    ref = cross(da, r0)
    out = np.zeros(len(A))
    for n in (cross(db, r0), cross(da, r1), cross(db, r1)):
        out = np.maximum(out, angle(ref, n))
    s = np.linspace(0.0, 1.0, samples)[:, None, None]
    r = (1.0 - s) * r0 + s * r1                       # (samples, k, 3) the strip's rulings
    return np.maximum(out, angle(np.cross(da, r), np.cross(db, r)).max(axis=0))


def _quad_grid_query(mesh_distance, Q: np.ndarray, samples: int):
    """``(distance (s, g), face (s, g), inner (g,) bool)``: the closest-point distances and faces of a
    ``samples`` × ``samples`` grid (``g`` points) of each bilinear quad ``Q (s,4,3)`` =
    ``(A_j, B_j, B_{j+1}, A_{j+1})``, ``(1−s)((1−t)A_j + tB_j) + s((1−t)A_{j+1} + tB_{j+1})``, corners
    included; ``inner`` marks the grid points off the quad's sides."""
    w = np.linspace(0.0, 1.0, samples)
    s, t = np.meshgrid(w, w, indexing="ij")
    s, t = s.ravel()[None, :, None], t.ravel()[None, :, None]
    P = (1 - s) * ((1 - t) * Q[:, None, 0] + t * Q[:, None, 1]) + s * ((1 - t) * Q[:, None, 3] + t * Q[:, None, 2])
    _, dist, face = mesh_distance.query(P.reshape(-1, 3))
    inner = ((s > 0) & (s < 1) & (t > 0) & (t < 1)).ravel()
    return dist.reshape(len(Q), -1), face.reshape(len(Q), -1), inner


def quad_mesh_distance(mesh_distance, Q: np.ndarray, samples: int = 5) -> np.ndarray:
    """``(s,)`` max distance to the mesh (a :class:`~pipeline.geometry.core.distance.MeshDistance`) of
    the ``samples`` × ``samples`` grid of points of each bilinear quad ``Q (s,4,3)``
    (:func:`_quad_grid_query`), corners included."""
    Q = np.asarray(Q, float)
    if not len(Q):
        return np.zeros(0)
    return _quad_grid_query(mesh_distance, Q, samples)[0].max(axis=1)


def strip_mesh_distance(mesh_distance, A: np.ndarray, B: np.ndarray, samples: int = 9) -> np.ndarray:
    """``(k,)`` :func:`quad_mesh_distance` of the strips between rulings ``j`` and ``j+1`` (the last strip
    wrapping round to ruling 0).  The rulings' ends lie on the mesh; this catches strips whose middle
    bridges a seam or a bulge."""
    nxt = (np.arange(len(A)) + 1) % len(A)
    return quad_mesh_distance(mesh_distance, np.stack([A, B, B[nxt], A[nxt]], axis=1), samples)


def _runs(link: np.ndarray, ok: np.ndarray, closed: bool) -> list:
    """Maximal runs of rulings ``j, j+1, ...`` joined by ``link[j]`` (index lists).  On a closed spine
    whose links all hold, one run of every ruling with the first repeated at the end."""
    k = len(link)
    if closed and link.all():
        return [list(range(k)) + [0]]
    runs, cur = [], []
    start = 0
    if closed and not link.all():
        start = int(np.flatnonzero(~link)[0]) + 1          # begin just after a break
    for i in range(k):
        j = (start + i) % k
        if not ok[j]:
            if cur:
                runs.append(cur)
            cur = []
            continue
        cur.append(j)
        if not link[j] or (not closed and j == k - 1):
            runs.append(cur)
            cur = []
    if cur:
        runs.append(cur)
    return runs


def _assign_faces(new, cen, free, tol, spacing, cKDTree, closest, face_patch, face_strip, offset) -> int:
    """Cover free faces by the strip quads of the new patches (see :func:`trace_patches`, step 5).
    Writes ``face_patch`` / ``face_strip`` in place; returns the number of faces covered."""
    tri, owner = [], []
    for q, p in enumerate(new):
        A, B = p.A, p.B
        for j in range(len(A) - 1):
            tri += [(A[j], A[j + 1], B[j + 1]), (A[j], B[j + 1], B[j])]
            owner += [(offset + q, j)] * 2
    if not tri:
        return 0
    T = np.asarray(tri)
    owner = np.asarray(owner)
    # samples along each quad triangle (about one per spacing) so long thin triangles are found
    n_s = np.maximum(2, np.ceil(np.linalg.norm(T[:, 2] - T[:, 0], axis=1) / spacing).astype(int) + 1)
    tid = np.repeat(np.arange(len(T)), n_s)
    w = np.concatenate([np.linspace(0, 1, c) for c in n_s])
    mid01 = 0.5 * (T[:, 0] + T[:, 1])
    S = mid01[tid] + w[:, None] * (T[tid, 2] - mid01[tid])
    tree = cKDTree(S)
    fid = np.flatnonzero(free)
    kq = min(8, len(S))
    _, nn = tree.query(cen[fid], k=kq)
    nn = nn.reshape(len(fid), kq)
    cand = tid[nn]                                     # (nf, kq) candidate triangles
    Pq = np.repeat(cen[fid], kq, axis=0)
    tc = cand.ravel()
    C = closest(Pq, T[tc, 0], T[tc, 1], T[tc, 2])
    dist = np.linalg.norm(Pq - C, axis=1).reshape(len(fid), kq)
    best = np.argmin(dist, axis=1)
    hit = dist[np.arange(len(fid)), best] <= tol
    t_best = cand[np.arange(len(fid)), best][hit]
    face_patch[fid[hit]] = owner[t_best, 0]
    face_strip[fid[hit]] = owner[t_best, 1]
    return int(hit.sum())
