"""Rulings traced over the faces of a mesh that is only approximately developable.

The edge-based extraction of :mod:`pipeline.geometry.rulings.edge_strips` needs a *discretely* developable mesh
(Definition 7.2: every non-flat vertex a hinge).  A flowed mesh is developable only up to the flow's
tolerance: its stars bend at several edges ("crumpled" stars of zero angle defect), so bent edges do
not chain into rulings.  Its shape is still ruled:

* :func:`vertex_normal_tensors`, :func:`face_ruling_field` — the ruling line field: the normals
  around a developable point lie near a great circle, and the ruling is orthogonal to all of them,
  the eigenvector of the *smallest* eigenvalue of ``T = Σ θ N Nᵀ / Σ θ`` (the matrix of the
  covariance energy, thesis §7.2.1); the middle eigenvalue measures the bend across the ruling;
* :func:`curved_developable_faces` — where tracing makes sense (bent, |K| small);
* :func:`trace_streamlines` — streamlines of a line field or straightest geodesics (unfolding across
  edges), vectorised over all traces, one face step per iteration;
* :func:`constant_normal_rulings` — the ruling through a point as the straightest geodesic along
  which the normal stays constant (secant steps on :func:`normal_trend`); far more accurate than the
  one-ring field on irregular or noisy meshes; :func:`constant_normal_field` turns the field of every
  face that way.

Patches of such rulings: :mod:`pipeline.geometry.rulings.traced_strips`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from pipeline.geometry.core.topology import face_adjacency, unique_edges, vertex_rings
from pipeline.geometry.core.quantities import cross, face_areas, face_normals, vertex_normal_moments


@dataclass(frozen=True)
class RulingField:
    """Per-face ruling line field: ``direction (m,3)`` unit vectors in the face planes (sign arbitrary),
    ``spread (m,)`` = sqrt(middle eigenvalue) (≈ angular spread of the normals across the rulings),
    ``anisotropy (m,)`` = sqrt(smallest / middle eigenvalue) (0 on an exact developable)."""

    direction: np.ndarray
    spread: np.ndarray
    anisotropy: np.ndarray


def vertex_normal_tensors(V, F, normals=None) -> np.ndarray:
    """``(n,3,3)`` angle-weighted second moment of the face normals around each vertex,
    ``T_v = Σ_{f∋v} θ_v^f N_f N_fᵀ / Σ_{f∋v} θ_v^f`` (the matrix of the covariance energy, thesis
    §7.2.1, without centring): :func:`~pipeline.geometry.core.quantities.vertex_normal_moments`."""
    return vertex_normal_moments(V, F, weighting="angle", normals=normals)


def _vertex_adjacency(F, n: int) -> sp.csr_matrix:
    """Row-normalised ``(I + A)`` over the mesh edges (uniform one-ring average)."""
    E, _ = unique_edges(F)
    i = np.concatenate([E[:, 0], E[:, 1], np.arange(n)])
    j = np.concatenate([E[:, 1], E[:, 0], np.arange(n)])
    A = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    return sp.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A


def face_ruling_field(V, F, smoothing: int = 1) -> RulingField:
    """The ruling line field per face: vertex tensors (:func:`vertex_normal_tensors`), averaged over
    the one-ring ``smoothing`` times, averaged over the face's corners, eigen-decomposed; the
    smallest-eigenvalue vector projected into the face plane is the ruling direction."""
    V, F = np.asarray(V, float), np.asarray(F, np.int64)
    N = face_normals(V, F)
    T = vertex_normal_tensors(V, F, N).reshape(len(V), 9)
    if smoothing:
        S = _vertex_adjacency(F, len(V))
        for _ in range(smoothing):
            T = S @ T
    Tf = T[F].mean(axis=1).reshape(-1, 3, 3)
    lam, vec = np.linalg.eigh(Tf)
    d = vec[:, :, 0]
    d = d - np.einsum("ij,ij->i", d, N)[:, None] * N
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    lam = np.maximum(lam, 0.0)
    spread = np.sqrt(lam[:, 1])
    aniso = np.sqrt(lam[:, 0] / np.maximum(lam[:, 1], 1e-300))
    return RulingField(direction=d, spread=spread, anisotropy=aniso)


def constant_normal_field(V, F, smoothing: int = 1, length: float | None = None, rounds: int = 4,
                          step: float = np.radians(8.0), max_turn: float = np.radians(60.0),
                          min_spread: float = 0.0) -> RulingField:
    """:func:`face_ruling_field` with each face's direction turned to the ruling through its centroid
    along which the normal stays constant (:func:`constant_normal_rulings` on straightest geodesics
    ``length`` each way, None: 8 mean edge lengths; ``rounds`` secant rounds from ``±step``, at most
    ``max_turn``); ``spread`` and ``anisotropy`` are the one-ring field's.  Faces whose one-ring spread
    is below ``min_spread`` (nearly planar: no direction to find) keep the one-ring direction.

    On an irregular triangulation the one-ring field is off by the normals' own error over a one-ring
    baseline (median 18° on the irregular tangent developable of ``tests/ruled_meshes.py``); the
    constant-normal test integrates the bend over the whole geodesic (median 1°)."""
    V, F = np.asarray(V, float), np.asarray(F, np.int64)
    field = face_ruling_field(V, F, smoothing)
    m = len(F)
    faces = np.flatnonzero(field.spread >= min_spread)
    if not len(faces):
        return field
    frame = MeshFrame.of(V, F)
    if length is None:
        length = 8.0 * float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    d0 = field.direction[faces]
    _, _, delta = constant_normal_rulings(frame, faces, np.full((len(faces), 3), 1.0 / 3.0), d0,
                                          np.ones(m, dtype=bool), length, rounds=rounds, step=step,
                                          max_turn=max_turn, final=False)
    c = cross(frame.N[faces], d0)
    c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-300)
    d = field.direction.copy()
    d[faces] = np.cos(delta)[:, None] * d0 + np.sin(delta)[:, None] * c
    return RulingField(direction=d, spread=field.spread, anisotropy=field.anisotropy)


def concentrated_defect(F, K: np.ndarray, factor: float = 5.0, rings: int = 2) -> np.ndarray:
    """``(n,)``: the angle defect ``K`` where it stands out of its neighbourhood, 0 elsewhere: ``K_v``
    kept when ``|K_v| > factor`` × the median ``|K|`` over the vertex's ``rings``-ring (itself
    included).  An irregular triangulation inscribed in a smooth developable has a defect noise of
    order (h/R)² spread evenly over it (over 5e-3 at a third of the vertices of a full irregular
    cylinder of 4.9k faces); a cone of a flowed mesh stands far above its neighbours, which the develop
    stage leaves at |K| ≈ 0, and a seam curve is a thin line in its rings.  A vertex median by sorting
    the ring's values per row (one lexsort over the ring matrix's entries)."""
    a = np.abs(np.asarray(K, float))
    n = len(a)
    ring = vertex_rings(F, n, rings)
    count = np.diff(ring.indptr)
    row = np.repeat(np.arange(n), count)
    values = a[ring.indices]
    values = values[np.lexsort((values, row))]
    median = values[ring.indptr[:-1] + count // 2]
    return np.where(a > factor * median, K, 0.0)


def curved_developable_faces(F, field: RulingField, defect: np.ndarray, spread_min: float,
                             anisotropy_max: float, defect_max: float, seam_corners: int = 0) -> np.ndarray:
    """Faces where rulings can be traced: bent across one direction (``spread >= spread_min``), with
    normals close to a great circle (``anisotropy <= anisotropy_max``) and at most ``seam_corners``
    corner vertices of angle defect ``|K| > defect_max`` (seam vertices; 0: every corner off the
    seams).  With 1, rulings run up to a seam curve but never across it: a face with a seam edge
    has two seam corners."""
    F = np.asarray(F, np.int64)
    seam = np.abs(defect) > defect_max
    return ((field.spread >= spread_min) & (field.anisotropy <= anisotropy_max)
            & (seam[F].sum(axis=1) <= seam_corners))


@dataclass(frozen=True)
class MeshFrame:
    """Per-face data the tracer needs: faces ``F``, corner positions ``X (m,3,3)``, unit normals ``N``,
    gradients of the barycentric coordinates ``G (m,3,3)`` (``G[f,i]`` = ∇λ_i = ``N × (x_{i+2} −
    x_{i+1}) / 2A``) and the face adjacency ``adj (m,3)``."""

    F: np.ndarray
    X: np.ndarray
    N: np.ndarray
    G: np.ndarray
    adj: np.ndarray
    VN: np.ndarray | None = None

    @staticmethod
    def of(V, F) -> "MeshFrame":
        V, F = np.asarray(V, float), np.asarray(F, np.int64)
        X = V[F]
        N = face_normals(V, F)
        A2 = 2.0 * face_areas(V, F)
        G = np.stack([cross(N, X[:, (i + 2) % 3] - X[:, (i + 1) % 3]) for i in range(3)], axis=1)
        G /= np.maximum(A2, 1e-300)[:, None, None]
        from pipeline.geometry.core.quantities import vertex_normals

        return MeshFrame(F=F, X=X, N=N, G=G, adj=face_adjacency(F), VN=vertex_normals(V, F, weighting="angle"))

    @cached_property
    def bary_offsets(self) -> np.ndarray:
        """``(m,3)``: ``1 − ∇λ_i·x_i`` per face and corner, so ``λ_i(p) = ∇λ_i·p + offset_i``."""
        return 1.0 - np.einsum("fij,fij->fi", self.G, self.X)

    @cached_property
    def hinges(self) -> tuple[np.ndarray, np.ndarray]:
        """``(E, W)``, each ``(m,3,3)``, for the edge opposite corner ``c`` of face ``f``: ``E[f,c]`` its
        unit direction ``(x_{c+2} − x_{c+1}) / |·|`` and ``W[f,c]`` the unit vector in the plane of the
        neighbour ``g = adj[f,c]`` perpendicular to it, pointing into ``g`` (``±N_g × E``, towards g's
        centroid); zero rows on boundary edges. What the geodesic tracer turns headings with,
        computed once per mesh instead of once per tracing step."""
        X, m = self.X, len(self.F)
        c = np.tile(np.arange(3), m)
        f = np.repeat(np.arange(m), 3)
        g = self.adj[f, c]
        p, q = X[f, (c + 1) % 3], X[f, (c + 2) % 3]
        e = q - p
        e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
        gg = np.maximum(g, 0)
        w = cross(self.N[gg], e)
        w = np.where((np.einsum("ij,ij->i", w, X[gg].mean(axis=1) - p) < 0)[:, None], -w, w)
        w[g < 0] = 0.0
        return e.reshape(m, 3, 3), w.reshape(m, 3, 3)


@dataclass(frozen=True)
class Streamlines:
    """Result of :func:`trace_streamlines`: per trace a polyline (CSR ``ptr`` over ``points``) and the
    face of each of its segments (``faces``, CSR ``ptr - arange``: segment ``s`` of trace ``t`` lies in
    ``faces[ptr[t] - t + s]``), and why it stopped (``reason``: 0 mesh boundary, 1 left the allowed
    faces, 2 the field turned more than ``max_turn`` (or no exit), 3 step or length limit)."""

    ptr: np.ndarray
    points: np.ndarray
    faces: np.ndarray
    reason: np.ndarray
    end_face: np.ndarray

    def split(self, n: int) -> tuple["Streamlines", "Streamlines"]:
        """The traces ``[0, n)`` and ``[n, len)`` as two Streamlines (CSR offsets rebased): lets one
        :func:`trace_streamlines` call trace two sets of seeds (e.g. both directions) at once."""
        p, q = self.ptr[:n + 1], self.ptr[n:]
        nt = len(self.ptr) - 1
        seg_n = p[-1] - n               # segments of the first n traces: ptr[n] - n
        first = Streamlines(ptr=p.copy(), points=self.points[:p[-1]], faces=self.faces[:seg_n],
                            reason=self.reason[:n], end_face=self.end_face[:n])
        second = Streamlines(ptr=q - q[0], points=self.points[q[0]:], faces=self.faces[seg_n:],
                             reason=self.reason[n:nt], end_face=self.end_face[n:nt])
        return first, second

    def polyline(self, t: int) -> np.ndarray:
        return self.points[self.ptr[t]:self.ptr[t + 1]]

    def crossed(self, t: int) -> np.ndarray:
        return self.faces[self.ptr[t] - t:self.ptr[t + 1] - t - 1]


def trace_streamlines(frame: MeshFrame, field: np.ndarray | None, allowed: np.ndarray, faces0: np.ndarray,
                      bary0: np.ndarray, dir0: np.ndarray, max_turn: float = np.radians(25.0),
                      max_length: float = np.inf, max_steps: int = 5000) -> Streamlines:
    """Streamlines of the line field ``field (m,3)`` from ``len(faces0)`` seeds at once.

    A trace at barycentric point ``b`` of face ``f`` moves in direction ``d`` = the field of ``f``
    with the sign of the current heading, exits where a barycentric coordinate reaches zero
    (``t = min_i −b_i / (∇λ_i·d)`` over ``∇λ_i·d < 0``) and continues in the face across that edge.
    It stops on the mesh boundary, on reaching a face outside ``allowed``, when the field turns by more
    than ``max_turn`` from one face to the next, or at the step/length limit.  If the field of the new
    face points straight back through the entry edge (a field parallel to that edge), the previous
    heading is kept for that step.  The loop is compiled
    (:func:`pipeline.geometry.rulings.streamline_kernel.walk_faces`).

    ``field=None`` traces *straightest geodesics* instead (Polthier & Schmies): the heading is carried
    across each edge by unfolding the two faces about it (the angle with the edge is kept), so on a
    developable surface the trace is a straight line of the development.
    """
    from pipeline.geometry.rulings.streamline_kernel import walk_faces

    f0 = np.ascontiguousarray(faces0, dtype=np.int64)
    b0 = np.ascontiguousarray(bary0, dtype=float).reshape(len(f0), 3)
    d0 = np.ascontiguousarray(dir0, dtype=float).reshape(len(f0), 3)
    if field is None:
        E, W = frame.hinges
        fld = np.zeros((1, 3))
    else:
        E = W = np.zeros((1, 3, 3))
        fld = np.ascontiguousarray(field, dtype=float)
    ptr, points, faces, reason, end_face = walk_faces(
        frame.F, np.ascontiguousarray(frame.X), np.ascontiguousarray(frame.G), frame.adj,
        np.ascontiguousarray(E), np.ascontiguousarray(W), fld, field is not None,
        np.ascontiguousarray(allowed, dtype=np.bool_), f0, b0, d0, float(np.cos(max_turn)),
        float(max_length), int(max_steps))
    return Streamlines(ptr=ptr, points=points, faces=faces, reason=reason, end_face=end_face)


def segment_table(sl: Streamlines, n_traces: int):
    """Per segment of every trace: ``(trace id, face, length, arc position of its midpoint, midpoint)``
    (vectorised over the CSR of :class:`Streamlines`)."""
    P, ptr = sl.points, sl.ptr
    last = np.zeros(len(P), dtype=bool)
    last[ptr[1:] - 1] = True
    i = np.flatnonzero(~last)
    tid = np.repeat(np.arange(n_traces), np.diff(ptr) - 1)
    ln = np.linalg.norm(P[i + 1] - P[i], axis=1)
    start = np.concatenate([[0], np.cumsum(np.diff(ptr) - 1)])[:-1]
    cum = np.cumsum(ln)
    before = np.concatenate([[0.0], cum])[start][tid]
    mid = cum - before - 0.5 * ln
    return tid, sl.faces, ln, mid, 0.5 * (P[i] + P[i + 1])


def normal_trend(frame: MeshFrame, fwd: Streamlines, back: Streamlines, c: np.ndarray) -> np.ndarray:
    """Least-squares slope, per trace pair, of ``N_f · c`` against the signed arc length ``s`` along the
    line made of trace ``fwd[t]`` (``s > 0``) and ``back[t]`` (``s < 0``), weighted by segment length.
    Zero on a ruling: the tangent plane is constant along it (thesis §7.1)."""
    k = len(c)
    tf, ff, lf, sf, mf = segment_table(fwd, k)
    tb, fb, lb, sb, mb = segment_table(back, k)
    t = np.concatenate([tf, tb])
    w = np.concatenate([lf, lb])
    x = np.concatenate([sf, -sb])
    fs = np.concatenate([ff, fb])
    if frame.VN is None:
        n = frame.N[fs]
    else:      # smoother: the vertex normals interpolated at the segment midpoints
        bc = barycentric_coordinates(frame, fs, np.vstack([mf, mb]))
        n = np.einsum("ti,tij->tj", bc, frame.VN[frame.F[fs]])
    y = np.einsum("ij,ij->i", n, c[t])
    W = np.bincount(t, weights=w, minlength=k)
    xm = np.bincount(t, weights=w * x, minlength=k) / np.maximum(W, 1e-300)
    ym = np.bincount(t, weights=w * y, minlength=k) / np.maximum(W, 1e-300)
    sxy = np.bincount(t, weights=w * (x - xm[t]) * (y - ym[t]), minlength=k)
    sxx = np.bincount(t, weights=w * (x - xm[t]) ** 2, minlength=k)
    return sxy / np.maximum(sxx, 1e-300)


def constant_normal_rulings(frame: MeshFrame, faces: np.ndarray, bary: np.ndarray, d0: np.ndarray,
                            allowed: np.ndarray, max_length: float, rounds: int = 3,
                            step: float = np.radians(3.0), max_turn: float = np.radians(25.0), final: bool = True):
    """Rulings through seed points as the straightest geodesics along which the normal stays constant.

    The heading at the seed is ``d(δ) = cos δ d0 + sin δ (N × d0)``.  Rotating a line on the surface
    by ``δ`` off the ruling makes its normal drift across it at a rate ≈ κ δ (first order in δ, and
    integrated over the whole line), so the root of :func:`normal_trend` in ``δ`` — found by secant
    steps from ``δ = 0, ±step`` (``rounds`` times, the step shrinking 4× each round, ``|δ| <= max_turn``)
    — is a far better ruling than the one-ring field ``d0`` on an irregular or noisy mesh.
    Returns ``(forward traces, backward traces, δ)`` (the traces are None with ``final=False``).
    """
    N = frame.N[faces]
    o = cross(N, d0)
    c = o / np.maximum(np.linalg.norm(o, axis=1, keepdims=True), 1e-300)
    k = len(faces)
    delta = np.zeros(k)

    def heading(dl, d, cc):
        return np.cos(dl)[:, None] * d + np.sin(dl)[:, None] * cc

    d3, c3 = np.tile(d0, (3, 1)), np.tile(c, (3, 1))
    fr, br = np.tile(faces, 3), np.tile(bary, (3, 1))
    for r in range(rounds):
        eps = step / 4 ** r
        h = heading(np.concatenate([delta - eps, delta, delta + eps]), d3, c3)
        fwd, bwd = _both_ways(frame, allowed, fr, br, h, max_length)
        b = normal_trend(frame, fwd, bwd, c3).reshape(3, k)
        slope = (b[2] - b[0]) / (2 * eps)
        ok = np.abs(slope) > 1e-12
        upd = np.where(ok, -b[1] / np.where(ok, slope, 1.0), 0.0)
        delta = np.clip(delta + np.clip(upd, -4 * eps, 4 * eps), -max_turn, max_turn)
    if not final:       # only the angles
        return None, None, delta
    h = heading(delta, d0, c)
    fwd, bwd = _both_ways(frame, allowed, faces, bary, h, max_length)
    return fwd, bwd, delta


def _both_ways(frame: MeshFrame, allowed: np.ndarray, faces: np.ndarray, bary: np.ndarray, h: np.ndarray,
               max_length: float) -> tuple[Streamlines, Streamlines]:
    """The straightest geodesics from the seeds (``faces``, ``bary``) along ``h`` and along ``-h``,
    traced in one :func:`trace_streamlines` call (each trace is independent of the others, so this is
    the two calls' result with half the per-step Python overhead)."""
    both = trace_streamlines(frame, None, allowed, np.concatenate([faces, faces]), np.vstack([bary, bary]),
                             np.vstack([h, -h]), max_length=max_length)
    return both.split(len(faces))


def barycentric_coordinates(frame: MeshFrame, faces: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``(k,3)`` barycentric coordinates of points ``P (k,3)`` in the planes of ``faces (k,)``:
    ``λ_i = 1 + ∇λ_i·(p − x_i)`` (gradients from :class:`MeshFrame`, the constant part
    ``1 − ∇λ_i·x_i`` once per face), clipped at 0 and renormalised to sum 1 (a point just outside its
    face is moved onto it)."""
    b = np.einsum("tij,tj->ti", frame.G[faces], P) + frame.bary_offsets[faces]
    b = np.clip(b, 0.0, None)
    return b / np.maximum(b.sum(axis=1, keepdims=True), 1e-300)

