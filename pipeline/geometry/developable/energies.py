"""Discrete developability energies of triangle meshes and their analytic gradients.

Thesis chapter 7 (§7.2) and appendix C (``/work/shared/reference/smoothness-energies-thesis.txt``).
Every energy is a function ::

    energy(V, F, topology=None) -> (E, G)

with ``E (n,)`` the per-vertex energy and ``G (n,3)`` the gradient of ``E.sum()`` with respect to
the vertex positions.  Pass a :class:`StarTopology` from :func:`star_topology` (built once per
connectivity) to make repeated evaluations cheap; without it the topology is rebuilt each call.

Conventions (chosen so the golden values below are reproduced, see the docstrings):

* Only *active* vertices carry energy: interior (not on a boundary edge), a single manifold fan
  and valence ≥ 4 (§7.2.5, "triple points").  Inactive vertices get ``E = 0`` but still move
  through the stars of their active neighbours.
* ``θ_i^f`` is the corner angle, ``N_f`` the unit face normal, ``N_i`` the unit area-weighted
  vertex normal.  Faces around a vertex are taken in cyclic counter-clockwise order.
* Gradients are assembled in reverse mode: each energy produces adjoints ``∂E/∂N_f``,
  ``∂E/∂θ_i^f`` (and for the enhanced energies ``∂E/∂(A_f N_f)``), which one vectorised pass
  turns into vertex gradients with (C.1)–(C.3).  At ties (equal partitions, equal candidate
  directions) one active piece is taken, giving a subgradient (appendix C.2/C.3).

Golden values (the project's reference sums over all vertices; reproduced to < 1e-7 relative by the tests):
icosahedron cov 11.577531, cov_max 1.7994412, cov_enhanced 13.369712, cov_enhanced_max 16.712396,
comb 4.2917961, comb_max 8.0; icosphere(2) cov 14.116839, cov_max 1.7088301, cov_enhanced
14.304434, cov_enhanced_max 13.812967, comb 3.7543753, comb_max 6.913469.  They fix three
normalisations: ``comb`` averages ½|N_a − N_b|² over all same-arc pairs, ``comb_max`` and
``cov_max`` carry a factor ½, ``cov_enhanced_max`` does not (full squared width).

Degenerate input: a zero-area face has no normal; stars containing one get NaN energy and
gradient (so a line search rejects the step) rather than silently wrong values.

Performance: the per-face, per-corner and per-star loops that dominate are compiled numba
kernels (:mod:`.kernels`: the face geometry, the reverse pass, cov's covariance with a cyclic
Jacobi 3×3 eigen-solver and its adjoints, cov_max's candidate search, the log map of the enhanced
energies and its adjoints), sequential, without fastmath, cached on disk; comb, comb_max and the
rest of cov_max / cov_enhanced_max stay numpy, batched per valence (vertex index last,
memory-bounded chunks, ``bincount`` scatters, ``np.take`` gathers).  No BLAS call is made (small
matrix products are slowed down badly by multithreaded BLAS on a loaded machine).  One energy +
gradient at 5.9k faces takes about 1–2.5 ms (cov_enhanced_max ~4 ms), see
``benchmarks/bench_energies.py`` and docs/decisions.md; the first call in a process loads the
compiled kernels from the cache (~0.2 s), compiling them once into it (5–15 s) when it is empty.
The kernels that mirror former numpy expressions give the same bits (comb, comb_max, cov_max are
bit-identical to the numpy implementation); the Jacobi eigenvectors of cov agree with LAPACK's to
rounding (the tests compare both on random and degenerate stars).

Note on (C.3): as printed, ``∇_{v_j} θ_i = N × (v_i − v_j)/|v_i − v_j|`` lacks a factor
``1/|v_i − v_j|`` (it is not homogeneous of degree −1); the code uses
``∇_{x_j} θ_i = −N × (x_j − x_i)/|x_j − x_i|²`` and ``∇_{x_k} θ_i = N × (x_k − x_i)/|x_k − x_i|²``
for a counter-clockwise face ``(i, j, k)``, verified by finite differences in the tests.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pipeline.geometry.core.topology import (
    as_faces,
    boundary_vertex_mask,
    star_corners,
    vertex_stars,
)
from pipeline.geometry.developable import kernels as _K

__all__ = [
    "ValenceGroup",
    "StarTopology",
    "star_topology",
    "comb",
    "comb_max",
    "cov",
    "cov_max",
    "cov_enhanced",
    "cov_enhanced_max",
    "ruling_directions",
    "ENERGIES",
    "energy",
]

# Candidate directions whose defining cross product is shorter than this are discarded
# (coincident normals; appendix C.3 "we simply omit redundant sites").
_DEGENERATE_CROSS = 1e-14
# Below this |N_f × N_i| the log map uses its Taylor series (φ/sin φ → 1).
_SMALL_SIN = 1e-3
# Per-group budget (array elements) for the (candidates × valence × vertices) arrays; small
# enough to keep the working set in cache, large enough to amortise numpy call overhead.
_CHUNK_ELEMENTS = 1 << 18


# ---------------------------------------------------------------------------------------------
# topology: stars grouped by valence, with per-valence candidate tables
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ValenceGroup:
    """All active vertices of one valence ``d`` as dense ``(k, d)`` batches.

    ``vertices (k,)``: vertex ids.  ``faces (k, d)``: their star faces in cyclic counter-clockwise
    order.  ``corners (k, d)``: flat corner index ``3 f + c`` of the centre vertex in each face.
    The remaining arrays depend only on ``d`` and are shared between meshes:

    * ``arc (P, d) bool``: the ``P = d(d−3)/2`` contiguous bipartitions of the cyclic star into
      two arcs of ≥ 2 faces each (row ``p`` marks the first arc, its complement is the second),
      the partitions ``𝒫_i`` of (7.3).
    * ``pair_a, pair_b (Q,)``: all ``Q = d(d−1)/2`` slot pairs ``a < b``; ``same_arc (P, Q) bool``
      whether the pair lies in one arc of partition ``p``; ``n_same (P,)`` the number of
      same-arc pairs ``n₁(n₁−1)/2 + n₂(n₂−1)/2``.
    * ``tri (T, 3) int``, ``tri_sign (T, 2)``: candidate Voronoi vertices for (7.8): every
      triple ``a < b < c`` with signs ``(1, s_b, s_c)`` of the sites ``±N`` (four sign patterns,
      the antipodal copies give the same lines).  Pairs ``(N_a, −N_a, N_b)`` (centre
      ``N_a × N_b``) are not needed for valence ≥ 4: with at most two distinct normals one of
      them repeats, and a triple through the repeated normal with opposite signs has that
      centre.
    * ``cut (P, 2)``: the arc ``[i, j)`` of each partition (the first arc of ``arc``);
      ``arc_slot, arc_mean (P, d)``: slot ``s`` and the row of its arc's mean in the stacked
      ``(first arcs, second arcs)`` means (``p`` or ``P + p``), for gathering deviations.
    * ``sdiff_a, sdiff_b (2Q,)``: the signed site differences ``s N_b − N_a`` of every pair
      ``a < b`` and sign ``s = ±1`` (row ``2q`` for ``+``, ``2q + 1`` for ``−``, sign
      ``sdiff_s``); ``tri_ib, tri_ic (T,)``: the rows of ``s_b N_b − N_a`` and ``s_c N_c − N_a``
      of each candidate triple, so the centres are cross products of two table rows.

    Each energy walks a group in vertex chunks (:func:`_chunks`) sized to its own per-vertex
    working set, so that the batched arrays stay cache-sized.
    """

    valence: int
    vertices: np.ndarray
    faces: np.ndarray
    corners: np.ndarray
    arc: np.ndarray
    pair_a: np.ndarray
    pair_b: np.ndarray
    same_arc: np.ndarray
    n_same: np.ndarray
    tri: np.ndarray
    tri_sign: np.ndarray
    cut: np.ndarray
    arc_slot: np.ndarray
    arc_mean: np.ndarray
    sdiff_a: np.ndarray
    sdiff_b: np.ndarray
    sdiff_s: np.ndarray
    tri_ib: np.ndarray
    tri_ic: np.ndarray


@dataclass(frozen=True, eq=False)
class StarTopology:
    """Connectivity-only data for the energies, built once by :func:`star_topology`.

    ``active (n,) bool``: vertices that carry energy (interior, one fan, valence ≥ 4).
    ``corner_vertex (3m,)``: ``F.ravel()``.  ``corner_active (3m,) bool``: corners at active
    vertices; ``active_corners (c,)`` their flat indices ``3 f + j`` (ascending),
    ``active_corner_vertex (c,)`` and ``active_corner_face (c,)`` their vertex and face.
    ``groups``: active vertices grouped by valence (:class:`ValenceGroup`).
    Reuse it for every evaluation on meshes with the same ``F`` (the flow rebuilds it after
    remeshing or subdivision).
    """

    n_vertices: int
    n_faces: int
    active: np.ndarray
    corner_vertex: np.ndarray
    corner_active: np.ndarray
    active_corners: np.ndarray
    active_corner_vertex: np.ndarray
    active_corner_face: np.ndarray
    groups: tuple[ValenceGroup, ...]


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@functools.lru_cache(maxsize=None)
def _valence_tables(d: int):
    """Partition, pair and triple tables for valence ``d`` (see :class:`ValenceGroup`)."""
    cuts = [(i, j) for i in range(d) for j in range(i + 2, d) if j - i <= d - 2]
    arc = np.zeros((len(cuts), d), dtype=bool)
    for p, (i, j) in enumerate(cuts):
        arc[p, i:j] = True
    pa, pb = np.triu_indices(d, 1)
    same = arc[:, pa] == arc[:, pb]
    n1 = arc.sum(1)
    n2 = d - n1
    n_same = (n1 * (n1 - 1) // 2 + n2 * (n2 - 1) // 2).astype(np.float64)
    tri, sign = [], []
    for a, b, c in itertools.combinations(range(d), 3):
        for sb, sc in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            tri.append((a, b, c))
            sign.append((sb, sc))
    tri = np.asarray(tri, dtype=np.int64).reshape(-1, 3)
    sign = np.asarray(sign, dtype=np.float64).reshape(-1, 2)
    cut = np.asarray(cuts, dtype=np.int64).reshape(-1, 2)
    pair_index = np.full((d, d), -1, dtype=np.int64)
    pair_index[pa, pb] = np.arange(len(pa))
    sdiff_a, sdiff_b = np.repeat(pa, 2).astype(np.int64), np.repeat(pb, 2).astype(np.int64)
    sdiff_s = np.tile([1.0, -1.0], len(pa))
    tri_ib = 2 * pair_index[tri[:, 0], tri[:, 1]] + (sign[:, 0] < 0)
    tri_ic = 2 * pair_index[tri[:, 0], tri[:, 2]] + (sign[:, 1] < 0)
    P = len(cuts)
    arc_slot = np.broadcast_to(np.arange(d, dtype=np.int64), (P, d))
    arc_mean = np.where(arc, np.arange(P)[:, None], P + np.arange(P)[:, None]).astype(np.int64)
    tables = (arc, pa.astype(np.int64), pb.astype(np.int64), same, n_same, tri, sign, cut,
              arc_slot, arc_mean, sdiff_a, sdiff_b, sdiff_s, tri_ib.astype(np.int64), tri_ic.astype(np.int64))
    return tuple(_readonly(x) for x in tables)


def star_topology(F, n: int | None = None) -> StarTopology:
    """Precompute the :class:`StarTopology` of faces ``F (m,3)`` on ``n`` vertices.

    Uses :func:`pipeline.geometry.core.topology.vertex_stars` for the cyclic counter-clockwise order.
    A vertex is active iff it is not on a boundary edge, its star is one closed fan (each face
    shares an edge with the next, cyclically) and it has ≥ 4 faces.
    """
    F = as_faces(F)
    if n is None:
        n = int(F.max()) + 1 if F.size else 0
    n = int(n)
    m = len(F)
    stars = vertex_stars(F, n)
    ptr, sfaces = stars.ptr, stars.faces
    scorner = star_corners(F, stars)
    count = np.diff(ptr)
    # one closed fan: the previous neighbour in slot s is the next neighbour in slot s+1 (cyclic)
    owner = np.repeat(np.arange(n), count)
    nxt_slot = np.arange(len(sfaces)) + 1
    nxt_slot = np.where(nxt_slot >= ptr[owner + 1], ptr[owner], nxt_slot)
    linked = F[sfaces, (scorner + 2) % 3] == stars.vertices[nxt_slot]
    closed = np.bincount(owner[~linked], minlength=n) == 0
    active = closed & ~boundary_vertex_mask(F, n) & (count >= 4)

    groups = []
    for d in np.unique(count[active]).tolist():
        verts = np.flatnonzero(active & (count == d))
        idx = ptr[verts][:, None] + np.arange(d)[None, :]
        gfaces = sfaces[idx]
        gcorners = 3 * gfaces + scorner[idx]
        groups.append(
            ValenceGroup(
                int(d),
                _readonly(verts.astype(np.int64)),
                _readonly(gfaces.astype(np.int64)),
                _readonly(gcorners.astype(np.int64)),
                *_valence_tables(int(d)),
            )
        )
    cv = F.ravel().copy()
    ca = active[cv]
    cidx = np.flatnonzero(ca)
    return StarTopology(
        n_vertices=n,
        n_faces=m,
        active=_readonly(active),
        corner_vertex=_readonly(cv),
        corner_active=_readonly(ca),
        active_corners=_readonly(cidx),
        active_corner_vertex=_readonly(cv[cidx]),
        active_corner_face=_readonly(cidx // 3),
        groups=tuple(groups),
    )


def _chunks(topo: StarTopology, per_vertex: Callable[[ValenceGroup], int]):
    """Yield the valence groups of ``topo`` cut into vertex chunks whose batched arrays have at
    most about ``_CHUNK_ELEMENTS`` elements (``per_vertex(g)`` elements per vertex)."""
    for g in topo.groups:
        k = len(g.vertices)
        step = max(32, _CHUNK_ELEMENTS // max(1, per_vertex(g)))
        if step >= k:
            yield g
            continue
        for lo in range(0, k, step):
            sl = slice(lo, lo + step)
            yield dataclasses.replace(
                g, vertices=g.vertices[sl], faces=g.faces[sl], corners=g.corners[sl]
            )


def _topology(F: np.ndarray, n: int, topology: StarTopology | None) -> StarTopology:
    if topology is None:
        return star_topology(F, n)
    if topology.n_vertices != n or topology.n_faces != len(F):
        raise ValueError(
            f"topology was built for {topology.n_vertices} vertices / {topology.n_faces} faces "
            f"but the mesh has {n} / {len(F)}; rebuild it with star_topology(F, n)."
        )
    return topology


# ---------------------------------------------------------------------------------------------
# face geometry and the shared reverse pass (appendix C.1)
# ---------------------------------------------------------------------------------------------


def _rows(A: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``A[idx]`` for an index array into the first axis (``np.take``: for ``(n,3)`` rows it is
    several times faster than fancy indexing, with the same result)."""
    return np.take(A, idx, axis=0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis of broadcastable arrays (cheaper than ``np.cross``)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over the last axis (length 3)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


class _Geometry:
    """Per-face quantities shared by the forward and reverse passes.

    ``Ec (3,m,3)``: the edge vectors of :func:`pipeline.geometry.core.quantities.edge_vectors`
    (edge opposite each corner, ``E_c = x_{c+2} − x_{c+1}``) stored component-major,
    ``Ec[x][f, c]`` = component ``x`` of ``E_c`` of face ``f``, so that the per-corner products
    of the reverse pass run over contiguous ``(m,3)`` arrays.  ``cross = E_1 × E_2 =
    (x_1 − x_0) × (x_2 − x_0) = 2 A_f N_f`` (as
    :func:`~pipeline.geometry.core.quantities.face_normals_unnormalized`).  ``theta (m,3)``: the
    corner angles of :func:`~pipeline.geometry.core.quantities.corner_angles`, computed here from the
    same edge vectors as ``atan2(2 A_f, −E_{c+1}·E_{c+2})`` (one cross product per face instead of
    one per corner; equal to ``corner_angles`` to rounding, checked in the tests).  ``theta`` and
    the squared edge lengths ``L2 (m,3)`` are None unless ``with_angles`` (the combinatorial
    energies need neither).  One compiled pass (:func:`.kernels.face_geometry`).
    """

    __slots__ = ("V", "F", "n", "cross", "dbl", "N", "Ec", "theta", "L2")

    def __init__(self, V, F, with_angles: bool = True):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = as_faces(F)
        self.n = len(self.V)
        if self.V.ndim != 2 or self.V.shape[1] != 3:
            raise ValueError(f"vertices must have shape (n, 3), got {self.V.shape}")
        if self.F.size and (self.F.min() < 0 or self.F.max() >= self.n):
            raise IndexError(f"face indices must lie in [0, {self.n}), got [{self.F.min()}, {self.F.max()}]")
        self.Ec, self.cross, self.dbl, self.N, theta, L2 = _K.face_geometry(self.V, self.F, with_angles)
        self.theta = theta if with_angles else None
        self.L2 = L2 if with_angles else None


def _backprop(geo: _Geometry, gN=None, gtheta=None, garea=None) -> np.ndarray:
    """Vertex gradient ``(n,3)`` from face/corner adjoints.

    ``gN (m,3)``: ∂E/∂N_f (any normal component is ignored, N_f is unit).  ``gtheta (m,3)``:
    ∂E/∂θ per corner.  ``garea (m,3)``: ∂E/∂(A_f N_f) (area vector).  Uses
    ``∇_{x_c} (q · A_f N_f) = ½ q × E_c`` (equivalent to (C.1)–(C.2)) with
    ``q = garea + (I − N Nᵀ) gN / A_f``, and the corner-angle gradients (C.3) (see the module
    note on its missing 1/length factor), regrouped per edge: edge ``e`` (opposite corner ``e``)
    adds ``±(∂E/∂θ_{e+1} − ∂E/∂θ_{e+2}) N × E_e / |E_e|²`` to its end points ``e+1`` / ``e+2``.
    One compiled pass over the faces (:func:`.kernels.backprop`).
    """
    m = len(geo.F)
    zeros = np.zeros((m, 3))
    if gtheta is not None and geo.L2 is None:
        raise ValueError("the corner-angle adjoint needs the geometry built with_angles")
    return _K.backprop(
        geo.F, geo.n, geo.Ec, geo.dbl, geo.N, geo.L2 if geo.L2 is not None else zeros,
        zeros if gN is None else np.ascontiguousarray(gN, dtype=np.float64),
        zeros if gtheta is None else np.ascontiguousarray(gtheta, dtype=np.float64),
        zeros if garea is None else np.ascontiguousarray(garea, dtype=np.float64),
        gN is not None, gtheta is not None, garea is not None,
    )


def _finish(E: np.ndarray, G: np.ndarray, geo: _Geometry, topo: StarTopology):
    """Mark the energy of active vertices touching a zero-area face as NaN (their normals are
    undefined; see the module docstring) and return ``(E, G)``."""
    bad = ~(geo.dbl > 0)
    if bad.any():
        verts = np.unique(geo.F[bad])
        E[verts[topo.active[verts]]] = np.nan
    return E, G


def _corner_to_face(gc: np.ndarray, m: int) -> np.ndarray:
    """Sum a corner-indexed ``(3m, ...)`` adjoint over the three corners of each face."""
    g = gc.reshape((m, 3) + gc.shape[1:])
    return g[:, 0] + g[:, 1] + g[:, 2]


def _scatter_slots(k: int, d: int, slots: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Accumulate ``values (k, r, 3)`` into star slots ``slots (k, r)`` → ``(k, d, 3)``
    (repeated slots add up)."""
    flat = (np.arange(k)[:, None] * d + slots).ravel()
    vals = values.reshape(-1, 3)
    out = np.empty((k * d, 3))
    for j in range(3):
        out[:, j] = np.bincount(flat, weights=vals[:, j], minlength=k * d)
    return out.reshape(k, d, 3)


# ---------------------------------------------------------------------------------------------
# combinatorial width (7.2)–(7.3), (7.7), appendix C.2
# ---------------------------------------------------------------------------------------------


def _star_normals(N: np.ndarray, g: ValenceGroup) -> np.ndarray:
    """Unit normals of a group's stars in vertex-last layout ``(d, 3, k)``."""
    return np.ascontiguousarray(_rows(N, g.faces.T).transpose(0, 2, 1))


def comb(V, F, topology: StarTopology | None = None):
    """Combinatorial width energy ``E_comb`` (7.2)–(7.3) and its gradient (C.2).

    Per active vertex: the minimum over the ``d(d−3)/2`` contiguous bipartitions ``{F₁, F₂}`` of
    the cyclic star (each arc ≥ 2 faces) of ::

        π(P) = Σ_{p} Σ_{σ₁<σ₂ ∈ F_p} ½ |N_σ₁ − N_σ₂|²  /  Σ_p n_p (n_p − 1)/2

    i.e. ½|N_a − N_b|² averaged over all same-arc pairs (the reference implementation's
    normalisation, reproducing the golden values; (7.2) itself normalises each arc separately,
    by ``1/n_p`` resp. ``1/n_p²`` — its two lines differ by a factor 2 for ordered pairs).
    Evaluated through ``Σ_{a<b ∈ F_p} |N_a − N_b|² = n_p Σ_{a ∈ F_p} |N_a − N̄_p|²`` with arc sums
    ``S_p`` from prefix sums over the cyclic order (as in the reference implementation). The
    partition is chosen on ``Σ_{a ∈ F_p} |N_a − N̄_p|² = n_p − |S_p|²/n_p`` (unit normals), which needs
    the arc sums only; the energy and gradient of the chosen partition are then formed from the
    explicit deviations ``N_a − N̄_p``, so hinge-like stars do not lose accuracy to cancellation.
    Returns ``(E (n,), ∇ΣE (n,3))``; at tied partitions the first is used (a subgradient).
    """
    geo = _Geometry(V, F, with_angles=False)
    topo = _topology(geo.F, geo.n, topology)
    m = len(geo.F)
    E = np.zeros(geo.n)
    gNc = np.zeros((3 * m, 3))
    for g in _chunks(topo, lambda g: 8 * len(g.cut) + 12 * g.valence):
        Ns = _star_normals(geo.N, g)  # (d,3,k)
        d, _, k = Ns.shape
        n1 = (g.cut[:, 1] - g.cut[:, 0]).astype(np.float64)
        n2 = d - n1
        pre = np.concatenate([np.zeros((1, 3, k)), np.cumsum(Ns, axis=0)])  # prefix sums
        S1 = np.take(pre, g.cut[:, 1], axis=0) - np.take(pre, g.cut[:, 0], axis=0)  # (P,3,k)
        S2 = pre[d][None] - S1
        q1 = S1[:, 0] ** 2 + S1[:, 1] ** 2 + S1[:, 2] ** 2  # |S_1|², (P,k)
        q2 = S2[:, 0] ** 2 + S2[:, 1] ** 2 + S2[:, 2] ** 2
        score = ((n1 * n1)[:, None] - q1 + (n2 * n2)[:, None] - q2) / g.n_same[:, None]
        best = np.argmin(score, axis=0)
        r = np.arange(k)
        first = g.arc[best]  # (k,d): slot in the chosen partition's first arc
        nb1, nb2 = n1[best], n2[best]
        mean1 = S1[best, :, r] / nb1[:, None]  # (k,3)
        mean2 = S2[best, :, r] / nb2[:, None]
        dev = Ns.transpose(2, 0, 1) - np.where(first[:, :, None], mean1[:, None, :], mean2[:, None, :])  # (k,d,3)
        w = np.where(first, nb1[:, None], nb2[:, None])  # (k,d): size of the slot's arc
        sq = dev[:, :, 0] ** 2 + dev[:, :, 1] ** 2 + dev[:, :, 2] ** 2
        ns = g.n_same[best]
        E[g.vertices] = 0.5 * (w * sq).sum(1) / ns
        # ∂π/∂N_s = n_arc(s) (N_s − N̄_arc(s)) / n_same
        gs = dev * (w / ns[:, None])[:, :, None]  # (k,d,3)
        gNc[g.corners.ravel()] = gs.reshape(-1, 3)
    G = _backprop(geo, gN=_corner_to_face(gNc, m))
    return _finish(E, G, geo, topo)


def comb_max(V, F, topology: StarTopology | None = None):
    """L∞ combinatorial width ``E_comb^max`` (7.7) and its subgradient (C.2).

    Per active vertex: ``min_P max_{σ₁,σ₂ in one arc of P} ½ |N_σ₁ − N_σ₂|²`` over the same
    contiguous bipartitions as :func:`comb` (the ½ is the reference implementation's convention,
    reproducing the golden values).  The gradient is that of the maximising pair of the
    minimising partition.
    """
    geo = _Geometry(V, F, with_angles=False)
    topo = _topology(geo.F, geo.n, topology)
    m = len(geo.F)
    E = np.zeros(geo.n)
    gNc = np.zeros((3 * m, 3))
    for g in _chunks(topo, lambda g: len(g.cut) * len(g.pair_a)):
        Ns = _star_normals(geo.N, g)  # (d,3,k)
        d, _, k = Ns.shape
        diff = Ns[g.pair_a] - Ns[g.pair_b]  # (Q,3,k)
        D = 0.5 * (diff[:, 0] ** 2 + diff[:, 1] ** 2 + diff[:, 2] ** 2)  # (Q,k)
        masked = np.where(g.same_arc[:, :, None], D[None], -1.0)  # (P,Q,k)
        pmax = masked.max(axis=1)  # (P,k)
        pbest = np.argmin(pmax, axis=0)
        r = np.arange(k)
        q = np.argmax(masked[pbest, :, r], axis=1)  # (k,)
        E[g.vertices] = pmax[pbest, r]
        dq = diff[q, :, r]  # (k,3): ∂(½|Na−Nb|²)/∂Na = Na − Nb
        slots = np.stack([g.pair_a[q], g.pair_b[q]], axis=1)
        gs = _scatter_slots(k, d, slots, np.stack([dq, -dq], axis=1))
        gNc[g.corners.ravel()] = gs.reshape(-1, 3)
    G = _backprop(geo, gN=_corner_to_face(gNc, m))
    return _finish(E, G, geo, topo)


# ---------------------------------------------------------------------------------------------
# covariance (7.4)–(7.5), (7.8), appendix C.3
# ---------------------------------------------------------------------------------------------


def _corner_covariance(cv, w, X, n):
    """``Σ_corners w X Xᵀ`` per vertex as ``(n,3,3)`` (bincount over the 6 unique entries)."""
    A = np.empty((n, 3, 3))
    W = w[:, None] * X
    for a in range(3):
        for b in range(a, 3):
            s = np.bincount(cv, weights=W[:, a] * X[:, b], minlength=n)
            A[:, a, b] = s
            A[:, b, a] = s
    return A


def cov(V, F, topology: StarTopology | None = None):
    """Covariance energy ``E_cov`` (7.4)–(7.5) and its gradient (C.4).

    Per active vertex ``λ_i``, the smallest eigenvalue of ``A_i = Σ_f θ_i^f N_f N_fᵀ`` (cyclic
    Jacobi, :func:`.kernels.smallest_eigenpair3`, in one compiled pass with the adjoints:
    :func:`.kernels.cov_adjoints`); the value is re-evaluated as ``Σ_f θ_i^f (x·N_f)²`` from the
    eigenvector ``x`` (non-negative, accurate near zero).  Gradient (C.4):
    ``∇λ = Σ_f (x·N_f)² ∇θ_i^f + 2 θ_i^f (x·N_f) (∇N_f)ᵀ x``.
    """
    geo = _Geometry(V, F)
    topo = _topology(geo.F, geo.n, topology)
    E, gN, gtheta = _K.cov_adjoints(
        geo.n, topo.active, topo.active_corners, topo.active_corner_vertex, geo.theta, geo.N
    )
    G = _backprop(geo, gN=gN, gtheta=gtheta)
    return _finish(E, G, geo, topo)


def cov_max(V, F, topology: StarTopology | None = None):
    """L∞ covariance energy ``E_cov^max`` (7.8) and its subgradient (appendix C.3).

    Per active vertex ``½ min_{|u|=1} max_f (u·N_f)²`` (the ½ is the reference implementation's
    convention, reproducing the golden values).  The minimiser is a vertex of the spherical
    Voronoi diagram of the sites ``±N_f``, i.e. the circumcentre
    ``u = (N_b − N_a) × (N_c − N_a)/|·|`` of some site triple (C.3): all triples with the four
    sign patterns are evaluated (hinges with two distinct normals are covered by triples
    through a repeated normal, see :class:`ValenceGroup`); candidates with a vanishing cross
    product are omitted, and a vertex without any candidate (all normals parallel: flat) gets 0.
    All candidates of a star are evaluated by a compiled kernel (:func:`.kernels.cov_max_search`,
    star by star, branch-free passes over the candidates); the centres use differences of unit
    normals, which stay accurate for nearly coincident normals.  The
    subgradient differentiates ``½ (u·N_M)²`` for the maximising face ``M`` including the
    dependence of ``u`` on its three defining normals; at the optimum ``u`` is equidistant from
    the three sites, so the choice of ``M`` among them does not matter.
    """
    geo = _Geometry(V, F)
    topo = _topology(geo.F, geo.n, topology)
    m = len(geo.F)
    E = np.zeros(geo.n)
    gNc = np.zeros((3 * m, 3))
    for g in topo.groups:
        Ns = _star_normals(geo.N, g)  # (d,3,k)
        d, _, k = Ns.shape
        # the candidate search star by star (compiled), the subgradient per group
        t, phi_t = _K.cov_max_search(
            geo.N, g.faces, g.sdiff_a, g.sdiff_b, g.sdiff_s, g.tri, g.tri_ib, g.tri_ic,
            _DEGENERATE_CROSS**2,
        )
        ok = np.isfinite(phi_t)
        r = np.arange(k)
        E[g.vertices] = np.where(ok, 0.5 * phi_t, 0.0)
        # subgradient of ½ h², h = u·N_M, u = normalize(B × C) for the winning candidate
        tt = g.tri[t]  # (k,3)
        sb, sc = g.tri_sign[t, 0], g.tri_sign[t, 1]
        Nk = Ns.transpose(2, 0, 1)  # (k,d,3)
        Na, Nb, Nc = Nk[r, tt[:, 0]], Nk[r, tt[:, 1]], Nk[r, tt[:, 2]]
        Bt = sb[:, None] * Nb - Na
        Ct = sc[:, None] * Nc - Na
        cr = _cross(Bt, Ct)
        nc = np.sqrt((cr * cr).sum(1))
        nc = np.where(ok, nc, 1.0)
        ut = cr / nc[:, None]
        Mi = np.argmax(np.abs((ut[:, None, :] * Nk).sum(2)), axis=1)  # (k,) maximising face
        NM = Nk[r, Mi]
        h = (ut * NM).sum(1) * ok
        q = (NM - (ut * NM).sum(1)[:, None] * ut) * (h / nc)[:, None]
        gB = _cross(Ct, q)
        gC = _cross(q, Bt)
        slots = np.stack([tt[:, 0], tt[:, 1], tt[:, 2], Mi], axis=1)
        contrib = np.stack([-gB - gC, sb[:, None] * gB, sc[:, None] * gC, h[:, None] * ut], axis=1)
        gs = _scatter_slots(k, d, slots, contrib)
        gNc[g.corners.ravel()] = gs.reshape(-1, 3)
    G = _backprop(geo, gN=_corner_to_face(gNc, m))
    return _finish(E, G, geo, topo)


# ---------------------------------------------------------------------------------------------
# enhanced covariance (7.6), (7.9), appendix C.4
# ---------------------------------------------------------------------------------------------


class _LogMap:
    """Per active corner: ``Ñ_i^f = φ_i^f v_i^f``, the face normal log-mapped to the tangent
    plane of the unit area-weighted vertex normal ``N_i`` (§7.2.3), and its 2-D coordinates
    ``(p1, p2)`` in a per-vertex orthonormal tangent basis ``(e1, e2)``.

    With ``c = N_f·N_i``, ``w = N_f − c N_i``, ``s = |w| = sin φ``, ``φ = atan2(s, c)``:
    ``Ñ = (φ/s) w``.  :meth:`backprop` maps adjoints ∂E/∂Ñ (per corner) and ∂E/∂N_i (per vertex)
    to area-vector and normal adjoints — the content of (C.5), derived directly:
    ``∂E/∂N_f = α N_i + (φ/s) g``, ``∂E/∂N_i += α N_f − (φ/s) c g`` with
    ``α = κ (g·w) − (φ/s)(g·N_i)``, ``κ = d(φ/s)/dc = (φ c − s)/s³`` (Taylor series for small
    ``s``).  The basis ``(e1, e2)`` only parametrises the plane; no derivative flows through it.
    """

    def __init__(self, geo: _Geometry, topo: StarTopology, vertex_normal: str = "area"):
        if vertex_normal not in ("area", "angle"):
            raise ValueError(f"vertex_normal must be 'area' or 'angle', not {vertex_normal!r}.")
        self.geo, self.n, self.m = geo, geo.n, len(geo.F)
        self.angle_weighted = vertex_normal == "angle"
        self.cidx = topo.active_corners
        self.cv = topo.active_corner_vertex
        (self.normMv, self.Nv, self.e1, self.e2, self.Nf, self.Nvc, self.c, self.w, self.ratio,
         self.kappa, self.Nt, self.p1, self.p2) = _K.log_map(
            geo.n, geo.F, self.cidx, self.cv, geo.N, geo.cross, geo.theta, self.angle_weighted,
            _SMALL_SIN,
        )

    def backprop(self, gNt: np.ndarray, gNv: np.ndarray | None = None):
        """``gNt (3,nc)`` per active corner (component-major), ``gNv (n,3)`` direct ∂E/∂N_i → ``(gN, garea, gtheta)``,
        face-indexed ``(m,3)`` normal, area-vector and corner-angle adjoints for
        :func:`_backprop` (``gtheta`` is None for the area-weighted normal, ``garea`` None for the
        angle-weighted one).  One compiled pass (:func:`.kernels.log_map_backprop`)."""
        geo = self.geo
        gN, garea, gtheta = _K.log_map_backprop(
            self.n, geo.F, self.cidx, self.cv, geo.N, geo.theta, self.normMv, self.Nv, self.Nf,
            self.Nvc, self.c, self.w, self.ratio, self.kappa, np.ascontiguousarray(gNt),
            np.zeros((self.n, 3)) if gNv is None else np.ascontiguousarray(gNv), self.angle_weighted,
        )
        if self.angle_weighted:
            return gN, None, gtheta
        return gN, garea, None


def cov_enhanced(V, F, topology: StarTopology | None = None, vertex_normal: str = "area"):
    """Enhanced covariance energy ``E_cov~`` (7.6) and its gradient ((C.4) with (C.5)).

    Per active vertex ``λ̃_i``, the smallest eigenvalue of the 2×2 matrix
    ``Ã_i = Σ_f θ_i^f Ñ_i^f (Ñ_i^f)ᵀ`` in the tangent plane of ``N_i`` (the 3×3 version has an
    extra zero eigenvalue along ``N_i``, which is excluded).  The eigenvector comes from the
    closed form ``½ atan2(2b, a − c)``; the value is re-evaluated as ``Σ θ (x·Ñ)²``.
    Gradient: (C.4) with ``Ñ_f`` for ``N_f``, then through the log map and ``N_i`` (which
    depends on every vertex of the star).

    Invariance: unchanged by rigid motions, scaling and 4-1 subdivision (all areas scale
    alike).  Inserting a vertex into a face or edge of a *curved* star is not neutral with the
    area-weighted ``N_i`` of §7.2.3 (the default): it re-weights that star's faces (a face split
    1-3 keeps two thirds of its area in the star, in two pieces, but all of its angle), so
    ``N_i`` and the log map move — by ~1 % of that vertex's energy on a noisy icosphere, ~1e-4 of
    the total. ``vertex_normal="angle"`` (``N_i ∝ Σ_f θ_i^f N_f``, tessellation-invariant like
    the angle weights of (7.6)) removes this exactly, but changes the golden values
    (icosphere(2): −0.32 %; the icosahedron is symmetric and unchanged), which were made with
    the area-weighted normal: both cannot hold, so the default reproduces the golden values and
    the tests show the invariance with the angle-weighted normal.
    """
    geo = _Geometry(V, F)
    topo = _topology(geo.F, geo.n, topology)
    n = geo.n
    E = np.zeros(n)
    if not topo.active.any():
        return E, np.zeros((n, 3))
    lm = _LogMap(geo, topo, vertex_normal)
    E, gNt, gtheta = _K.cov_enhanced_adjoints(
        n, topo.active, lm.cidx, lm.cv, geo.theta, lm.p1, lm.p2, lm.e1, lm.e2
    )
    gN, garea, gth = lm.backprop(gNt)
    if gth is not None:
        gtheta += gth
    G = _backprop(geo, gN=gN, gtheta=gtheta, garea=garea)
    return _finish(E, G, geo, topo)


def cov_enhanced_max(V, F, topology: StarTopology | None = None, vertex_normal: str = "area"):
    """L∞ enhanced covariance energy ``E_cov~^max`` (7.9) and its subgradient (appendix C.4).

    Per active vertex ``min_{|u|=1, u⊥N_i} max_{f,g} (u·(Ñ_f − Ñ_g))²``: the squared minimum
    width of the log-mapped polygon (no ½ — the reference implementation's convention,
    reproducing the golden values).  The minimum width of a convex polygon is attained
    perpendicular to one of its edges, so ``u = N_i × (Ñ_b − Ñ_a)/|·|`` is evaluated for every
    pair ``a < b`` (C.4), in 2-D tangent coordinates (pair differences of 2-D cross products);
    pairs with ``Ñ_a = Ñ_b`` are omitted and a vertex with no candidate (all ``Ñ`` equal, e.g.
    flat) gets 0.  Subgradient: of ``(u·(Ñ_+ − Ñ_−))²`` for the extreme faces ``±`` of the
    minimising pair, including the dependence of ``u`` on ``Ñ_a, Ñ_b, N_i``.
    ``vertex_normal``: as for :func:`cov_enhanced` (``"angle"``: exactly unchanged by inserting a
    flat vertex, but not the golden values).
    """
    geo = _Geometry(V, F)
    topo = _topology(geo.F, geo.n, topology)
    m, n = len(geo.F), geo.n
    E = np.zeros(n)
    if not topo.active.any():
        return E, np.zeros((n, 3))
    lm = _LogMap(geo, topo, vertex_normal)
    pos = np.full(3 * m, -1, dtype=np.int64)  # corner → row of the log-map arrays
    pos[lm.cidx] = np.arange(len(lm.cidx))
    gNt = np.zeros((3, len(lm.cidx)))
    gNv = np.zeros((n, 3))
    for g in _chunks(topo, lambda g: (len(g.pair_a) + g.valence) * g.valence):
        P = np.ascontiguousarray(pos[g.corners.T])  # (d,k)
        d, k = P.shape
        X1, X2 = lm.p1[P], lm.p2[P]  # (d,k)
        S = X1[:, None] * X2[None, :] - X2[:, None] * X1[None, :]  # (d,d,k) 2-D cross
        pa, pb = g.pair_a, g.pair_b
        proj = S[pb] - S[pa]  # (Q,d,k)  det(N_i, Ñ_b − Ñ_a, Ñ_f)
        d1, d2 = X1[pb] - X1[pa], X2[pb] - X2[pa]
        dd2 = d1 * d1 + d2 * d2  # (Q,k)
        width = proj.max(axis=1) - proj.min(axis=1)
        valid = dd2 > _DEGENERATE_CROSS**2
        val = np.where(valid, width * width / np.where(valid, dd2, 1.0), np.inf)
        q = np.argmin(val, axis=0)
        r = np.arange(k)
        ok = np.isfinite(val[q, r])
        E[g.vertices] = np.where(ok, val[q, r], 0.0)
        # subgradient in 3-D
        pq = proj[q, :, r]  # (k,d)
        ipq, imq = np.argmax(pq, axis=1), np.argmin(pq, axis=1)
        Pk = P.T  # (k,d)
        Ntk = np.take(lm.Nt, Pk, axis=1).transpose(1, 2, 0)  # (k,d,3)
        Nv = lm.Nv[g.vertices]
        a_s, b_s = g.pair_a[q], g.pair_b[q]
        dv = Ntk[r, b_s] - Ntk[r, a_s]
        nd = np.where(ok, np.sqrt(_dot(dv, dv)), 1.0)
        y = dv / nd[:, None]
        u = _cross(Nv, y)
        rr = Ntk[r, ipq] - Ntk[r, imq]
        wq = _dot(u, rr) * ok
        qu = (2.0 * wq)[:, None] * rr  # ∂E/∂u
        gNv[g.vertices] += _cross(y, qu)  # u = N_i × y
        gy = _cross(qu, Nv)
        gdv = (gy - _dot(gy, y)[:, None] * y) / nd[:, None]  # y = dv/|dv|
        gu = (2.0 * wq)[:, None] * u
        slots = np.stack([ipq, imq, b_s, a_s], axis=1)
        contrib = np.stack([gu, -gu, gdv, -gdv], axis=1)
        gs = _scatter_slots(k, d, slots, contrib)
        gNt[:, Pk.ravel()] = gs.reshape(-1, 3).T
    gN, garea, gtheta = lm.backprop(gNt, gNv)
    G = _backprop(geo, gN=gN, garea=garea, gtheta=gtheta)
    return _finish(E, G, geo, topo)


# ---------------------------------------------------------------------------------------------
# rulings and registry
# ---------------------------------------------------------------------------------------------


def ruling_directions(V, F, topology: StarTopology | None = None) -> np.ndarray:
    """Per-vertex ruling direction ``(n,3)``: unit eigenvector of the smallest eigenvalue of the
    normal covariance matrix ``A_i = Σ_f θ_i^f N_f N_fᵀ`` (7.5) (§7.3.3).

    For a hinge this is the direction of its ruling line (``∝ N₁ × N₂``).  Defined up to sign
    (a line field).  Computed at every vertex with at least one face, including boundary and
    low-valence vertices (where it is the best-fit direction of the same matrix); rows of
    unreferenced vertices are zero.  The eigenvector comes from the Jacobi solver of :func:`cov`
    (:func:`.kernels.smallest_eigenvectors3`).  ``topology`` is accepted for API symmetry and unused.
    """
    geo = _Geometry(V, F)
    n = geo.n
    cv = geo.F.ravel()
    A = _corner_covariance(cv, geo.theta.ravel(), np.repeat(geo.N, 3, axis=0), n)
    used = np.bincount(cv, minlength=n) > 0
    R = np.zeros((n, 3))
    R[used] = _K.smallest_eigenvectors3(np.ascontiguousarray(A[used]))  # NaN rows where A is not finite
    return R


EnergyFn = Callable[..., "tuple[np.ndarray, np.ndarray]"]

#: The six energies by name.
ENERGIES: dict[str, EnergyFn] = {
    "comb": comb,
    "comb_max": comb_max,
    "cov": cov,
    "cov_max": cov_max,
    "cov_enhanced": cov_enhanced,
    "cov_enhanced_max": cov_enhanced_max,
}


def energy(name: str, V, F, topology: StarTopology | None = None):
    """Evaluate the energy called ``name`` (a key of :data:`ENERGIES`): ``(E (n,), G (n,3))``."""
    try:
        fn = ENERGIES[name]
    except KeyError:
        raise ValueError(
            f"unknown developability energy {name!r}; choose one of {', '.join(ENERGIES)}."
        ) from None
    return fn(V, F, topology)
