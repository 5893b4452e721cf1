"""Ruled B-spline surfaces through the rulings of a PQ-strip patch, and their quality measures.

A patch is an ordered list of rulings ``A[i] -> B[i]`` (i = 0..k-1; the two rails are the curves
through the ``A`` and through the ``B`` end points).  Its surface is

    S(u, v) = (1 − v) A(u) + v B(u),      u ∈ [0, 1],  v ∈ [0, 1],

degree 1 in ``v`` (across = along each ruling) and cubic in ``u`` (along the rails).  Both rails are
interpolated with ONE shared parameter list ``u_i`` (chord length of the mid-curve ``(A_i + B_i)/2``)
and therefore share one knot vector: ``S(u_i, ·)`` is exactly the mesh ruling ``A_i B_i``.

Everything numerical (evaluation, twist, deviation, curvature) is done with scipy B-splines that are
the same polynomials as the OCC surface built from them (:mod:`pipeline.fabrication.occ_export`:
same poles and knots); the toolpath is in :mod:`pipeline.fabrication.toolpath`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

# ---------------------------------------------------------------------------------------------
# rails with one shared parameterisation
# ---------------------------------------------------------------------------------------------


def shared_parameters(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Parameter ``u_i ∈ [0, 1]`` per ruling from the chord length of the mid-curve ``(A_i + B_i)/2``."""
    M = 0.5 * (np.asarray(A, float) + np.asarray(B, float))
    d = np.linalg.norm(np.diff(M, axis=0), axis=1)
    if d.sum() <= 0:  # all mid points equal (e.g. a fan around one point): fall back to rail A + B
        d = np.linalg.norm(np.diff(A, axis=0), axis=1) + np.linalg.norm(np.diff(B, axis=0), axis=1)
    d = np.maximum(d, 1e-12 * max(d.max(), 1e-300))
    u = np.concatenate([[0.0], np.cumsum(d)])
    return u / u[-1]


@dataclass(frozen=True)
class RuledPatch:
    """A ruled B-spline surface: rails ``A(u)``, ``B(u)`` with one knot vector ``t`` and degree ``k``."""

    t: np.ndarray        # full (clamped) knot vector
    degree: int
    poles_a: np.ndarray  # (np, 3)
    poles_b: np.ndarray  # (np, 3)
    u: np.ndarray        # parameters of the mesh rulings
    A: np.ndarray        # mesh ruling end points (rail A), (k,3)
    B: np.ndarray        # (k,3)

    @property
    def rail_a(self) -> BSpline:
        return BSpline(self.t, self.poles_a, self.degree)

    @property
    def rail_b(self) -> BSpline:
        return BSpline(self.t, self.poles_b, self.degree)

    def evaluate(self, u, v) -> np.ndarray:
        """``S(u, v)`` for broadcastable arrays ``u``, ``v``; shape ``broadcast + (3,)``."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        a, b = self.rail_a(u.ravel()), self.rail_b(u.ravel())
        vv = v.ravel()[:, None]
        return ((1 - vv) * a + vv * b).reshape(u.shape + (3,))

    def frames(self, u, v):
        """``(S, S_u, S_v, S_uu, S_uv)`` at broadcast ``u, v`` (flattened, each ``(N,3)``)."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        u, v = u.ravel(), v.ravel()[:, None]
        ra, rb = self.rail_a, self.rail_b
        a, b = ra(u), rb(u)
        a1, b1 = ra(u, 1), rb(u, 1)
        if self.degree >= 2:
            a2, b2 = ra(u, 2), rb(u, 2)
        else:
            a2 = b2 = np.zeros_like(a)
        return ((1 - v) * a + v * b, (1 - v) * a1 + v * b1, b - a, (1 - v) * a2 + v * b2, b1 - a1)

    def normals(self, u, v, with_validity: bool = False):
        """Unit normals ``S_u × S_v`` (flattened); with ``with_validity`` also a mask of the points where
        the normal is defined (not at a stationary rail point, e.g. the apex of a fan strip)."""
        _, su, sv, _, _ = self.frames(u, v)
        n = np.cross(su, sv)
        ln = np.linalg.norm(n, axis=1)
        unit = n / np.maximum(ln, 1e-300)[:, None]
        if not with_validity:
            return unit
        ok = ln > 1e-9 * np.maximum(np.linalg.norm(su, axis=1) * np.linalg.norm(sv, axis=1), 1e-300)
        ok &= np.linalg.norm(su, axis=1) > 1e-9 * np.linalg.norm(sv, axis=1)
        return unit, ok


def has_stationary_rail(A: np.ndarray, B: np.ndarray, rel: float = 1e-6) -> bool:
    """True when consecutive rulings share an end point (a fan strip: one rail stands still), where a
    cubic rail would loop back and fold the surface."""
    L = np.median(np.linalg.norm(np.asarray(B) - np.asarray(A), axis=1))
    seg = np.minimum(np.linalg.norm(np.diff(A, axis=0), axis=1), np.linalg.norm(np.diff(B, axis=0), axis=1))
    return bool(len(seg) and seg.min() <= rel * L)


def rail_degree_with_less_twist(A: np.ndarray, B: np.ndarray, u: np.ndarray, margin: float = np.radians(0.5),
                                samples: int = 8, limit: float = np.inf) -> int:
    """3 (cubic rails) unless the cubic ruled surface through the rulings ``A_i B_i`` twists more than
    the piecewise-linear one (the planar-quad strips themselves) by over ``margin`` radians, or more
    than ``limit`` radians (the strips' own twist limit, which the linear rails keep), then 1.

    Interpolating rails with very uneven steps (noisy traced rulings, fans) makes the cubic overshoot
    between rulings, twisting — even folding — a surface whose quads are flat; the linear rails keep
    each strip's own (small) twist.  Exact smooth developables keep their cubic rails."""
    if has_stationary_rail(A, B) or len(A) < 3:
        return 1
    cubic = fit_ruled_patch(A, B, u=u, degree=3)
    linear = fit_ruled_patch(A, B, u=u, degree=1)
    tc = ruling_twist(cubic, sample_parameters(cubic.u, samples)).max()
    tl = ruling_twist(linear, sample_parameters(linear.u, samples)).max()
    return 1 if tc > min(tl + margin, max(limit, tl)) else 3


def fit_ruled_patch(A: np.ndarray, B: np.ndarray, u: np.ndarray | None = None, degree: int | None = 3) -> RuledPatch:
    """Interpolate both rails through the ruling end points at ONE shared parameter list ``u``
    (default :func:`shared_parameters`): cubic (not-a-knot) B-splines with identical knots, so the
    v-iso-curve at ``u_i`` is exactly the ruling ``A_i B_i``.  Fewer than 4 rulings: degree k−1.
    ``degree=None``: cubic unless :func:`has_stationary_rail`, then piecewise linear rails (the planar
    quads of the strips themselves)."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    if len(A) < 2:
        raise ValueError("a ruled patch needs at least two rulings")
    u = shared_parameters(A, B) if u is None else np.asarray(u, float)
    if degree is None:
        degree = 1 if has_stationary_rail(A, B) else 3
    k = min(degree, len(A) - 1)
    sa = make_interp_spline(u, A, k=k)
    sb = make_interp_spline(u, B, k=k)
    if not np.array_equal(sa.t, sb.t):  # cannot happen with one parameter list; guard anyway
        raise RuntimeError("rails ended up with different knot vectors")
    pa, pb = np.array(sa.c), np.array(sb.c)
    # clamped ends: the end poles are the end rulings' points (set exactly, not up to the solve's
    # rounding), so a patch joining another at a common ruling carries the identical straight edge
    pa[[0, -1]], pb[[0, -1]] = A[[0, -1]], B[[0, -1]]
    return RuledPatch(t=np.asarray(sa.t), degree=k, poles_a=pa, poles_b=pb, u=u, A=A, B=B)


class PatchRails(NamedTuple):
    """One patch of the strips artifact read as its two rails: the patch index, rail A and rail B
    points ``(k,3)`` (the rulings' end points), the rail keys ``(a, b)`` that identify shared rails,
    the ruling ids and whether the rulings were traced."""

    patch: int
    A: np.ndarray
    B: np.ndarray
    keys: tuple
    rulings: np.ndarray
    traced: bool


def end_point_keys(ends: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """One key per distinct ruling end point: ``(keys (k,2), snapped (k,2,3))`` for the end points
    ``ends (k,2,3)``.  End points closer than ``tol`` (chained) share a key and are snapped to the
    coordinates of the first of them, so rails through the same points are built from bit-identical
    data (edge rulings ending at one vertex, a ruling listed by two patches, traced rulings meeting)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    P = np.asarray(ends, float).reshape(-1, 3)
    if not len(P):
        return np.zeros((0, 2), np.int64), np.zeros((0, 2, 3))
    pairs = cKDTree(P).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(P), len(P)))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, len(P))
    np.minimum.at(first, label, np.arange(len(P)))
    key = first[label]                       # the lowest index of its cluster: stable, deterministic
    return key.reshape(-1, 2).astype(np.int64), P[key].reshape(-1, 2, 3)


def strip_patch_rails(arrays, tol_rel: float = 1e-7) -> list[PatchRails]:
    """Every patch of a strips artifact's ``arrays`` (``ruling_ends``, ``patch_rulings`` /
    ``patch_reversed`` / ``patch_ptr``, ``patch_traced``) as :class:`PatchRails`.  Rulings are read as
    their end points, so edge chains and rulings traced across faces are milled alike; the rail keys are
    :func:`end_point_keys` at ``tol_rel`` of the end points' bounding diagonal (equal keys: the same
    point, whichever ruling or patch it ends), and the rails run through the snapped points."""
    ends = np.asarray(arrays["ruling_ends"], float)
    pr, prev, pp = arrays["patch_rulings"], arrays["patch_reversed"], arrays["patch_ptr"]
    traced = arrays["patch_traced"]
    flat = ends.reshape(-1, 3)
    diag = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) if len(flat) else 0.0
    keys, snapped = end_point_keys(ends, tol_rel * max(diag, 1e-300))
    out = []
    for p in range(len(pp) - 1):
        ids = pr[pp[p]:pp[p + 1]]
        flip = prev[pp[p]:pp[p + 1]].astype(int)
        rows = np.arange(len(ids))
        rail_keys = (keys[ids, flip][rows], keys[ids, 1 - flip][rows])
        out.append(PatchRails(p, snapped[ids, flip], snapped[ids, 1 - flip], rail_keys, ids, bool(traced[p])))
    return out


def auto_rail_degrees(patches: list[PatchRails], params: list, scale: float, degree: int | None,
                      limit: float = np.inf) -> list[int]:
    """Rail degree of each patch's surface: ``degree`` when given; ``None`` (auto): traced rulings are
    noisy samples of a smooth ruling field and their lengths step with the faces they end in, so cubic
    rails through them overshoot (off the part, twisting): a traced patch keeps its planar-quad strips
    (degree 1, the discrete developable itself); an edge patch gets
    :func:`rail_degree_with_less_twist` at ``scale`` with its parameters ``params`` and twist ``limit``
    (radians)."""
    return [degree if degree is not None
            else (1 if p.traced else rail_degree_with_less_twist(p.A * scale, p.B * scale, u, limit=limit))
            for p, u in zip(patches, params)]


# ---------------------------------------------------------------------------------------------
# quality measures
# ---------------------------------------------------------------------------------------------


def ruling_normals(patch: RuledPatch, u: np.ndarray, nv: int):
    """Unit normals ``S_u × S_v`` at ``nv`` points along the ruling at each ``u``: ``(N (len(u), nv, 3),
    ok (len(u), nv)`` where the normal is defined, ``n0``, ``n1`` (len(u), 3) the first and last defined
    normal of each ruling)."""
    u = np.asarray(u, float)
    v = np.linspace(0.0, 1.0, nv)
    N, ok = patch.normals(np.repeat(u, nv), np.tile(v, len(u)), with_validity=True)
    N, ok = N.reshape(len(u), nv, 3), ok.reshape(len(u), nv)
    first = np.argmax(ok, axis=1)
    last = nv - 1 - np.argmax(ok[:, ::-1], axis=1)
    rows = np.arange(len(u))
    return N, ok, N[rows, first], N[rows, last]


def ruling_twist(patch: RuledPatch, u: np.ndarray, nv: int = 9) -> np.ndarray:
    """Normal twist along the ruling at each ``u`` (radians): the angle between the surface normals at
    the two ends of the ruling (normals rotate monotonically along a ruling; undefined normals at a
    stationary rail point are skipped).  Zero for a developable ruled surface (the tangent plane is
    constant along a ruling); near 180° where the surface folds over (crossing rails)."""
    _, _, n0, n1 = ruling_normals(patch, u, nv)
    return np.arctan2(np.linalg.norm(np.cross(n0, n1), axis=1), np.einsum("ij,ij->i", n0, n1))


def sample_parameters(u_rulings: np.ndarray, per_span: int) -> np.ndarray:
    """``per_span`` evenly spaced parameters inside each span ``[u_i, u_{i+1}]`` plus the ends."""
    s = np.linspace(0.0, 1.0, per_span + 1)[:-1]
    u = (u_rulings[:-1, None] + np.diff(u_rulings)[:, None] * s[None, :]).ravel()
    return np.concatenate([u, u_rulings[-1:]])


def deviation_from_surface(patch: RuledPatch, mesh_distance, per_span: int = 6, nv: int = 7) -> np.ndarray:
    """Max distance per span from the surface to a mesh region given as a
    :class:`~pipeline.geometry.core.distance.MeshDistance`: ``S(u, v)`` sampled at ``per_span + 1``
    parameters ``u`` over each span ``[u_i, u_{i+1}]`` and ``nv`` parameters ``v ∈ [0, 1]``."""
    s = np.linspace(0.0, 1.0, per_span + 1)
    v = np.linspace(0.0, 1.0, nv)
    u = (patch.u[:-1, None] + (patch.u[1:] - patch.u[:-1])[:, None] * s[None, :])      # (spans, per_span+1)
    P = patch.evaluate(u.reshape(-1, 1), v[None, :]).reshape(-1, 3)
    _, d, _ = mesh_distance.query(P)
    return d.reshape(len(patch.u) - 1, -1).max(axis=1)


def patch_strip_faces(face_patch: np.ndarray, face_strip: np.ndarray, patch: int, first_strip: int,
                      strips: int, traced: bool) -> list[np.ndarray]:
    """The mesh faces of each of a patch's ``strips`` strips (global strip index ``first_strip + j``):
    the faces of strip ``j``; for a traced patch (rulings cross faces) those of strips ``j−1..j+1``.
    A strip without faces gets all of the patch's faces (all faces when the patch has none)."""
    mine = np.flatnonzero(face_patch == patch)
    if not len(mine):
        mine = np.arange(len(face_patch))
    j_of = face_strip[mine] - first_strip            # strip index within the patch
    out = []
    for j in range(strips):
        fs = mine[(np.abs(j_of - j) <= 1) if traced else (j_of == j)]
        out.append(fs if len(fs) else mine)
    return out


def surface_orientation(patch: RuledPatch, face_normals: np.ndarray, strip_faces: list) -> float:
    """+1 when the surface normal ``S_u × S_v`` agrees with the mesh normals of the strips' faces (the
    sum over strips of the mean ``N_f · n(u_mid, ½)``, ``u_mid`` the middle of the strip's span is
    ``>= 0``), else −1."""
    dots = []
    for j, fs in enumerate(strip_faces):
        um = 0.5 * (patch.u[j] + patch.u[j + 1])
        dots.append(float((face_normals[fs] @ patch.normals(um, 0.5)[0]).mean()) if len(fs) else 0.0)
    return 1.0 if np.sum(dots) >= 0 else -1.0


def deviation_near_faces(patch: RuledPatch, V: np.ndarray, F: np.ndarray, adjacency: np.ndarray,
                         faces: np.ndarray, rings: int = 2, max_rings: int = 12) -> np.ndarray:
    """:func:`deviation_from_surface` against the mesh faces in the mask ``faces`` grown by rings of
    neighbours (``adjacency`` from :func:`~pipeline.geometry.core.topology.face_adjacency`): a patch's
    surface against the mesh around its faces (a traced patch's strips cross faces; an edge strip's quad
    may span faces beside its flat region). The region starts at ``rings`` rings and grows
    two rings at a time, up to ``max_rings``, while the largest deviation still drops by more than 1 %:
    a drop means part of the surface lay over faces outside the region, measured to the region's far
    edge (spot: a patch measured 4.0 mm with 2 rings and 0.87 mm against its whole neighbourhood).
    It stops once the footprint is covered, before the region reaches other parts of the model."""
    from pipeline.geometry.core.distance import MeshDistance

    region = np.asarray(faces, dtype=bool).copy()

    def grow(k: int) -> None:
        for _ in range(k):
            nb = adjacency[region].ravel()
            region[nb[nb >= 0]] = True

    grow(rings)
    dev = deviation_from_surface(patch, MeshDistance(V, F[region]))
    while rings < max_rings and not region.all():
        grow(2)
        rings += 2
        wider = deviation_from_surface(patch, MeshDistance(V, F[region]))
        dropped = wider.max() < 0.99 * dev.max()
        dev = wider
        if not dropped:
            break
    return dev


def ruling_offset_from_mesh(patch: RuledPatch) -> float:
    """Max distance of the surface's v-iso-lines at the ruling parameters from the mesh rulings."""
    v = np.linspace(0.0, 1.0, 5)
    S = patch.evaluate(patch.u[:, None], v[None, :])
    L = patch.A[:, None, :] * (1 - v)[None, :, None] + patch.B[:, None, :] * v[None, :, None]
    return float(np.linalg.norm(S - L, axis=2).max())


def span_areas(patch: RuledPatch, u_edges: np.ndarray, order: int = 4) -> np.ndarray:
    """Area of the surface over each parameter span ``[u_edges[i], u_edges[i+1]] × [0, 1]``:
    Gauss–Legendre quadrature of ``|S_u × S_v|`` (``order`` nodes per span in u, 3 in v, exact for the
    bilinear pieces of linear rails up to the square root)."""
    u_edges = np.asarray(u_edges, float)
    if len(u_edges) < 2:
        return np.zeros(0)
    gu, wu = np.polynomial.legendre.leggauss(order)
    gv, wv = np.polynomial.legendre.leggauss(3)
    a, b = u_edges[:-1], u_edges[1:]
    uu = (0.5 * (a + b))[:, None] + 0.5 * (b - a)[:, None] * gu[None, :]          # (spans, order)
    vv = 0.5 + 0.5 * gv
    _, su, sv, _, _ = patch.frames(np.repeat(uu.ravel(), 3), np.tile(vv, uu.size))
    J = np.linalg.norm(np.cross(su, sv), axis=1).reshape(len(a), order, 3)
    return 0.25 * (b - a) * np.einsum("sov,o,v->s", J, wu, wv)


def across_curvature(patch: RuledPatch, u, v, normal_sign: np.ndarray | float = 1.0) -> np.ndarray:
    """Normal curvature across the rulings (direction ⊥ ``S_v`` in the tangent plane) at ``(u, v)``,
    positive when the centre of curvature lies on the side of ``normal_sign · (S_u × S_v)``."""
    _, su, sv, suu, suv = patch.frames(u, v)
    n = np.cross(su, sv)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300) * np.reshape(normal_sign, (-1, 1))
    E, Fm, G = (np.einsum("ij,ij->i", a, b) for a, b in ((su, su), (su, sv), (sv, sv)))
    Lf, Mf = np.einsum("ij,ij->i", suu, n), np.einsum("ij,ij->i", suv, n)
    dv = -Fm / np.maximum(G, 1e-300)
    num = Lf + 2 * Mf * dv
    den = E + 2 * Fm * dv + G * dv * dv
    return num / np.maximum(den, 1e-300)


def surface_twist_and_deviation(surfaces: list[RuledPatch], mesh_distance, per_span: int = 8,
                                nv: int = 5) -> dict:
    """Twist and deviation sampled on ``surfaces`` (e.g. the faces read back from STEP,
    :func:`pipeline.fabrication.occ_export.ruled_bspline_faces`): the twist (:func:`ruling_twist`) at
    ``per_span`` parameters per knot span of each surface, and the distance to the mesh
    (``mesh_distance``, a :class:`~pipeline.geometry.core.distance.MeshDistance`, same units as the
    surfaces) of ``nv`` points along each of those rulings.  Returns degrees and distances:
    ``twist_mean``, ``twist_max``, ``deviation_mean``, ``deviation_max`` (0 without surfaces)."""
    if not surfaces:
        return {"twist_mean": 0.0, "twist_max": 0.0, "deviation_mean": 0.0, "deviation_max": 0.0}
    tw, pts = [], []
    v = np.linspace(0.0, 1.0, nv)
    for s in surfaces:
        u = sample_parameters(s.u, per_span)
        tw.append(np.degrees(ruling_twist(s, u)))
        pts.append(s.evaluate(u[:, None], v[None, :]).reshape(-1, 3))
    tw = np.concatenate(tw)
    _, d, _ = mesh_distance.query(np.concatenate(pts))
    return {"twist_mean": float(tw.mean()), "twist_max": float(tw.max()), "deviation_mean": float(d.mean()),
            "deviation_max": float(d.max())}


def surface_triangles(surfaces: list[RuledPatch], per_span: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """``(PV, PF)``: each surface triangulated along its rulings (degree 1 across: a ruling is a
    straight segment), ``per_span`` rulings per knot span (:func:`sample_parameters`), two triangles
    between consecutive ones; vertices shared within a surface, not between surfaces."""
    PV, PF, off = [], [], 0
    for s in surfaces:
        u = sample_parameters(s.u, per_span)
        P = s.evaluate(u[:, None], np.array([[0.0, 1.0]])).reshape(-1, 3)      # (nu·2, 3): A_i, B_i
        i = 2 * np.arange(len(u) - 1) + off
        PF.append(np.concatenate([np.stack([i, i + 1, i + 3], 1), np.stack([i, i + 3, i + 2], 1)]))
        PV.append(P)
        off += len(P)
    if not PV:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(PV), np.concatenate(PF).astype(np.int64)


def surface_union_share(surfaces: list[RuledPatch], V: np.ndarray, F: np.ndarray, tol: float) -> float:
    """Share of the area of the mesh ``(V, F)`` that the ``surfaces`` cover, overlaps counted once
    (:func:`~pipeline.geometry.core.coverage.covered_share` of their :func:`surface_triangles`, mesh
    points within ``tol`` of a surface and inside it; same units as the surfaces)."""
    from pipeline.geometry.core.coverage import covered_share

    PV, PF = surface_triangles(surfaces)
    return covered_share(V, F, PV, PF, tol)


def surface_arrays(surfaces: list[RuledPatch]) -> dict:
    """The surfaces as flat arrays (the milling artifact's ``surface_*``): ``surface_degree (ns,)``,
    knots and poles in CSR form (``surface_knot_ptr`` / ``surface_knots``, ``surface_pole_ptr`` /
    ``surface_poles_a_mm`` / ``surface_poles_b_mm``); read back by :func:`surfaces_from_arrays`."""
    return {
        "surface_degree": np.array([s.degree for s in surfaces], dtype=np.int64),
        "surface_knot_ptr": np.concatenate([[0], np.cumsum([len(s.t) for s in surfaces])]).astype(np.int64),
        "surface_knots": np.concatenate([s.t for s in surfaces]) if surfaces else np.zeros(0),
        "surface_pole_ptr": np.concatenate([[0], np.cumsum([len(s.poles_a) for s in surfaces])]).astype(np.int64),
        "surface_poles_a_mm": np.vstack([s.poles_a for s in surfaces]) if surfaces else np.zeros((0, 3)),
        "surface_poles_b_mm": np.vstack([s.poles_b for s in surfaces]) if surfaces else np.zeros((0, 3)),
    }


def surfaces_from_arrays(arrays) -> list[RuledPatch]:
    """The :class:`RuledPatch` list stored by :func:`surface_arrays` (``u`` the distinct knots, ``A``/``B``
    the rails there)."""
    kp, pp = np.asarray(arrays["surface_knot_ptr"]), np.asarray(arrays["surface_pole_ptr"])
    out = []
    for i, k in enumerate(np.asarray(arrays["surface_degree"]).tolist()):
        t = np.asarray(arrays["surface_knots"])[kp[i]:kp[i + 1]]
        pa = np.asarray(arrays["surface_poles_a_mm"])[pp[i]:pp[i + 1]]
        pb = np.asarray(arrays["surface_poles_b_mm"])[pp[i]:pp[i + 1]]
        u = np.unique(t)
        out.append(RuledPatch(t=t, degree=int(k), poles_a=pa, poles_b=pb, u=u, A=BSpline(t, pa, k)(u),
                              B=BSpline(t, pb, k)(u)))
    return out


def curves_off_boundary(points: np.ndarray, V: np.ndarray, F: np.ndarray, tol: float) -> int:
    """How many of the sampled curves ``points (e, n, 3)`` (e.g. the free edges of the sewn shells) leave
    the boundary of the mesh ``(V, F)`` by more than ``tol`` at some sample (all of them when the mesh
    is closed): free edges inside the model, around unmilled regions or between unsewn neighbours."""
    from pipeline.geometry.core.distance import SegmentDistance
    from pipeline.geometry.core.topology import boundary_edges

    E = boundary_edges(F)
    if not len(points) or not len(E):
        return int(len(points))
    _, d, _ = SegmentDistance(V, E).query(points.reshape(-1, 3))
    return int((d.reshape(len(points), -1).max(axis=1) > tol).sum())
