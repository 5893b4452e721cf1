"""Planar-quad strips: move ruling end points as little as possible so every strip quad is planar.

A patch of rulings ``A_i -> B_i`` (i = 0..k-1) bounds the quads ``(A_i, B_i, B_{i+1}, A_{i+1})``; with
piecewise-linear rails the ruled surface between two rulings is the bilinear patch through that quad,
and it is developable (its normal constant along each ruling: no twist) exactly when the quad is
planar.  Traced rulings of a flowed mesh bound quads that are planar only up to the flow's tolerance.

:func:`planarize_quads` is the projection onto planar quads: the nearest point set (least squares
over all moved points) on which every quad's diagonals meet, found by Gauss–Newton steps on the
linearised coplanarity constraints, with a cap ``max_move`` on every point's move (quads that would
need more are released: left as they are).  Points are shared by index, so patches that share a ruling
end point move it together.  :func:`quad_planarity` is the planarity measure of the milling targets (distance between the
diagonal lines over their mean length); :func:`planarize_strip_arrays` applies the projection to the
strips stage's arrays (``ruling_ends`` and what depends on them).

A quad that is already planar to ``tol`` in a group of quads (connected by shared points) that is all
planar is left bit for bit: on an exact discrete developable the projection does nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, diags
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve


# ---------------------------------------------------------------------------------------------
# the measure
# ---------------------------------------------------------------------------------------------


def _diagonals(P: np.ndarray):
    """``(u, v, w)`` of quads ``P (q,4,3)`` with corners ``a, b, c, d`` in cyclic order: ``u = b − a``,
    ``v = c − a`` (diagonal a→c), ``w = d − b`` (diagonal b→d)."""
    a, b, c, d = P[:, 0], P[:, 1], P[:, 2], P[:, 3]
    return b - a, c - a, d - b


def diagonal_distance(P: np.ndarray) -> np.ndarray:
    """Distance between the diagonal lines of quads ``P (q,4,3)`` (corners in cyclic order):

        dist = |u · (v × w)| / |v × w|,   u = b − a,  v = c − a,  w = d − b,

    0 when the quad is planar (its diagonal lines meet) or has a repeated corner (a triangle); for
    parallel diagonals (|v × w| = 0) the distance of ``b`` from the line ``a c``."""
    P = np.asarray(P, float).reshape(-1, 4, 3)
    u, v, w = _diagonals(P)
    n = np.cross(v, w)
    nn = np.linalg.norm(n, axis=1)
    vv = np.maximum(np.einsum("ij,ij->i", v, v), 1e-300)
    off = u - (np.einsum("ij,ij->i", u, v) / vv)[:, None] * v          # b off the line a c
    scale = np.sqrt(vv) + np.linalg.norm(w, axis=1)
    meet = nn > 1e-12 * scale * scale
    out = np.linalg.norm(off, axis=1)
    out[meet] = np.abs(np.einsum("ij,ij->i", u[meet], n[meet])) / nn[meet]
    return out


def quad_planarity(P: np.ndarray) -> np.ndarray:
    """Non-planarity of quads ``P (q,4,3)`` (cyclic corners) as the milling targets define it: the distance
    between the diagonals (:func:`diagonal_distance`) over their mean length ``(|c − a| + |d − b|)/2``
    (0 for a quad whose diagonals have no length)."""
    P = np.asarray(P, float).reshape(-1, 4, 3)
    _, v, w = _diagonals(P)
    mean = 0.5 * (np.linalg.norm(v, axis=1) + np.linalg.norm(w, axis=1))
    return np.divide(diagonal_distance(P), mean, out=np.zeros(len(P)), where=mean > 0)


def strip_quads(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The ``k − 1`` quads ``(A_i, B_i, B_{i+1}, A_{i+1})`` (cyclic corners) of a patch with rails
    ``A, B (k,3)``: ``(k−1, 4, 3)``."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    return np.stack([A[:-1], B[:-1], B[1:], A[1:]], axis=1)


def plane_fit_errors(P: np.ndarray) -> np.ndarray:
    """Max distance of each quad's corners ``P (q,4,3)`` to their least-squares plane (the plane through
    the centroid normal to the smallest principal axis): the strips artifact's ``strip_planarity``."""
    P = np.asarray(P, float).reshape(-1, 4, 3)
    if not len(P):
        return np.zeros(0)
    Q = P - P.mean(axis=1, keepdims=True)
    _, vec = np.linalg.eigh(np.einsum("qki,qkj->qij", Q, Q))
    return np.abs(np.einsum("qki,qi->qk", Q, vec[:, :, 0])).max(axis=1)


# ---------------------------------------------------------------------------------------------
# the projection
# ---------------------------------------------------------------------------------------------


def coplanarity(X: np.ndarray, quads: np.ndarray):
    """Coplanarity constraint of each quad and its gradient: ``(g (q,), grad (q,4,3))`` with

        g = u · (v × w),   u = b − a,  v = c − a,  w = d − b      (6 × the signed volume of a b c d)
        ∂g/∂a = −v × w − w × u,  ∂g/∂b = v × w − u × v,  ∂g/∂c = w × u,  ∂g/∂d = u × v,

    ``X (n,3)`` the points, ``quads (q,4)`` their indices in cyclic order (a, b, c, d)."""
    u, v, w = _diagonals(X[quads])
    vw, wu, uv = np.cross(v, w), np.cross(w, u), np.cross(u, v)
    g = np.einsum("ij,ij->i", u, vw)
    return g, np.stack([-vw - wu, vw - uv, wu, uv], axis=1)


@dataclass(frozen=True)
class Planarized:
    """What :func:`planarize_quads` returns: the moved points ``X (n,3)``, each point's move ``move (n,)``,
    the quads ``released (q,) bool`` (left non-planar: planarity needed a move over ``max_move``) and
    ``skipped (q,) bool`` (degenerate: fewer than 4 distinct corners or no diagonal cross product), the
    Gauss–Newton ``iterations`` run in all and the release ``rounds``."""

    X: np.ndarray
    move: np.ndarray
    released: np.ndarray
    skipped: np.ndarray
    iterations: int
    rounds: int


def _degenerate(X0: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Quads with a repeated corner index (triangles: always planar) or diagonals with (nearly) no
    cross product (their coplanarity has no usable gradient)."""
    s = np.sort(quads, axis=1)
    repeated = (np.diff(s, axis=1) == 0).any(axis=1)
    _, v, w = _diagonals(X0[quads])
    nn = np.linalg.norm(np.cross(v, w), axis=1)
    return repeated | (nn <= 1e-10 * np.linalg.norm(v, axis=1) * np.linalg.norm(w, axis=1))


def _groups_to_solve(n: int, quads: np.ndarray, active: np.ndarray, off: np.ndarray) -> np.ndarray:
    """``(q,) bool``: the active quads in a group (quads joined by shared points) that holds an active
    quad off planarity (``off``); all-planar groups are left alone."""
    q = np.flatnonzero(active)
    if not len(q):
        return active.copy()
    cols = quads[q][:, 1:].ravel()
    first = np.repeat(quads[q, 0], 3)
    graph = coo_matrix((np.ones(len(cols)), (first, cols)), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    bad = np.zeros(label.max() + 1, dtype=bool)
    bad[label[quads[q[off[q]], 0]]] = True
    out = np.zeros(len(quads), dtype=bool)
    out[q] = bad[label[quads[q, 0]]]
    return out


def _project(X0: np.ndarray, quads: np.ndarray, scale: np.ndarray, tol: float, iterations: int):
    """Gauss–Newton projection of ``X0`` onto ``{X : h_q(X) = 0}`` with ``h_q = g_q / scale_q``
    (:func:`coplanarity`, ``scale_q = |v × w|`` at ``X0`` so ``h_q`` is the signed diagonal distance):

        X_{t+1} = X0 − Jᵀ (J Jᵀ + μ I)⁻¹ (h(X_t) + J (X0 − X_t)),    J = ∂h/∂X at X_t,

    the least-squares nearest point of the linearised constraint set each step (μ = 1e-12 × the
    mean diagonal of J Jᵀ keeps the normal matrix definite).  Stops when every ``|h_q| <= tol_q``.
    Returns ``(X, iterations)``."""
    n, q = len(X0), len(quads)
    X = X0.copy()
    cols = (3 * quads[:, :, None] + np.arange(3)[None, None, :]).reshape(q, 12)
    rows = np.repeat(np.arange(q), 12)
    x0 = X0.ravel()
    it = 0
    for it in range(1, iterations + 1):
        g, grad = coplanarity(X, quads)
        h = g / scale
        if np.all(np.abs(h) <= tol):
            return X, it - 1
        J = coo_matrix(((grad.reshape(q, 12) / scale[:, None]).ravel(), (rows, cols.ravel())),
                       shape=(q, 3 * n)).tocsr()
        JJ = (J @ J.T).tocsc()
        mu = 1e-12 * float(JJ.diagonal().mean())
        r = h + J @ (x0 - X.ravel())
        y = spsolve(JJ + diags(np.full(q, mu)).tocsc(), r)
        X = (x0 - J.T @ np.atleast_1d(y)).reshape(n, 3)
    return X, it


def planarize_quads(X0: np.ndarray, quads: np.ndarray, max_move: float, tol_rel: float = 1e-12,
                    iterations: int = 12, rounds: int = 8) -> Planarized:
    """Move the points ``X0 (n,3)`` as little as possible (least squares over all of them) so that every
    quad ``quads (q,4)`` (point indices, cyclic corners a b c d) is planar, no point moving more than
    ``max_move``.

    The nearest planar configuration is found by :func:`_project` (Gauss–Newton on the coplanarity
    constraints ``u · (v × w) = 0``, :func:`coplanarity`) up to ``tol_rel`` of each quad's mean diagonal
    (the :func:`quad_planarity` measure).  A point that would move more than ``max_move`` releases the
    quads it is a corner of (they stay as they are) and the projection is redone from ``X0`` with the
    rest, at most ``rounds`` times; any move still over the cap is then shortened to ``max_move``
    (a last resort that leaves those quads slightly non-planar).  Degenerate quads (:func:`_degenerate`)
    are skipped, and groups of quads that are planar to ``tol_rel`` already are not touched (bit for bit).

    Invariant under rigid motions and scaling of ``X0`` together with ``max_move``."""
    X0 = np.asarray(X0, float)
    quads = np.asarray(quads, np.int64).reshape(-1, 4)
    n, q = len(X0), len(quads)
    skipped = _degenerate(X0, quads) if q else np.zeros(0, bool)
    released = np.zeros(q, dtype=bool)
    if not q or n == 0:
        return Planarized(X0.copy(), np.zeros(n), released, skipped, 0, 0)
    _, v, w = _diagonals(X0[quads])
    scale = np.maximum(np.linalg.norm(np.cross(v, w), axis=1), 1e-300)
    tol = tol_rel * 0.5 * (np.linalg.norm(v, axis=1) + np.linalg.norm(w, axis=1))
    off = np.abs(coplanarity(X0, quads)[0] / scale) > tol
    X, total, r = X0.copy(), 0, 0
    for r in range(1, rounds + 1):
        solve = _groups_to_solve(n, quads, ~skipped & ~released, off)
        if not solve.any():
            X = X0.copy()
            break
        Y, it = _project(X0, quads[solve], scale[solve], tol[solve], iterations)
        total += it
        X = X0.copy()
        pts = np.unique(quads[solve])
        X[pts] = Y[pts]
        over = np.linalg.norm(X - X0, axis=1) > max_move
        if not over.any():
            break
        release = solve & over[quads].any(axis=1)
        if not release.any():
            break
        released |= release
    move = X - X0
    norm = np.linalg.norm(move, axis=1)
    cap = norm > max_move
    X[cap] = X0[cap] + move[cap] * (max_move / norm[cap])[:, None]
    return Planarized(X, np.linalg.norm(X - X0, axis=1), released, skipped, total, r)


# ---------------------------------------------------------------------------------------------
# the strips stage's arrays
# ---------------------------------------------------------------------------------------------


def shared_end_points(ends: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """``(index (k,2), X (n,3))``: one point per distinct ruling end point of ``ends (k,2,3)``; end points
    closer than ``tol`` (chained) are one point, at the coordinates of the first of them (as the milling
    stage's rail keys join them), so a point two rulings or two patches share moves once."""
    from scipy.spatial import cKDTree

    P = np.asarray(ends, float).reshape(-1, 3)
    if not len(P):
        return np.zeros((0, 2), np.int64), np.zeros((0, 3))
    pairs = cKDTree(P).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(P), len(P)))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, len(P))
    np.minimum.at(first, label, np.arange(len(P)))
    return label.reshape(-1, 2).astype(np.int64), P[first]


def patch_quads(index: np.ndarray, patch_rulings: np.ndarray, patch_reversed: np.ndarray,
                patch_ptr: np.ndarray) -> np.ndarray:
    """``(s,4)`` point indices of every strip quad ``(A_j, B_j, B_{j+1}, A_{j+1})`` in patch order (the
    order of ``strip_planarity``): ``index (k,2)`` from :func:`shared_end_points`, the patches as CSR of
    ruling ids and whether each is read backwards (so all start on rail A)."""
    pr = np.asarray(patch_rulings, np.int64)
    flip = np.asarray(patch_reversed, bool).astype(np.int64)
    a, b = index[pr, flip], index[pr, 1 - flip]
    starts = np.zeros(len(pr) + 1, dtype=bool)
    starts[np.asarray(patch_ptr, np.int64)] = True
    j = np.flatnonzero(~starts[1:len(pr)])        # consecutive rulings of one patch
    return np.stack([a[j], b[j], b[j + 1], a[j + 1]], axis=1)


def moved_polylines(points: np.ndarray, ptr: np.ndarray, ends: np.ndarray, new_ends: np.ndarray) -> np.ndarray:
    """The ruling polylines ``points`` (CSR ``ptr``) carried along with their end points: point ``x`` of
    ruling ``r`` moves by ``(1 − t) Δ0 + t Δ1`` (``Δ`` the moves of the ends, ``t`` the parameter of ``x``
    projected on the old end-point segment, clipped to [0, 1]), so each polyline still runs end to end."""
    counts = np.diff(np.asarray(ptr, np.int64))
    r = np.repeat(np.arange(len(counts)), counts)
    e0, e1 = ends[r, 0], ends[r, 1]
    d = e1 - e0
    t = np.clip(np.einsum("ij,ij->i", points - e0, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0, 1)
    delta = new_ends - ends
    out = points + (1 - t)[:, None] * delta[r, 0] + t[:, None] * delta[r, 1]
    out[ptr[:-1][counts > 0]] = new_ends[counts > 0, 0]
    out[ptr[1:][counts > 0] - 1] = new_ends[counts > 0, 1]
    return out


def strip_quad_points(arrays: dict, tol_rel: float = 1e-7):
    """``(index (k,2), X0 (n,3), quads (s,4))`` of a strips artifact's ``arrays``: the distinct ruling end
    points (:func:`shared_end_points` at ``tol_rel`` of their bounding diagonal), each ruling's two point
    indices, and every strip quad's corners (:func:`patch_quads`)."""
    ends = np.asarray(arrays["ruling_ends"], float)
    flat = ends.reshape(-1, 3)
    diag = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) if len(flat) else 0.0
    index, X0 = shared_end_points(ends, tol_rel * max(diag, 1e-300))
    return index, X0, patch_quads(index, arrays["patch_rulings"], arrays["patch_reversed"], arrays["patch_ptr"])


def quad_planarity_metrics(X: np.ndarray, quads: np.ndarray, suffix: str = "") -> dict:
    """``quad_planarity_max`` / ``quad_planarity_mean`` (+ ``suffix``) of the quads ``X[quads]``
    (:func:`quad_planarity`; 0 without quads)."""
    q = quad_planarity(X[quads]) if len(quads) else np.zeros(0)
    return {f"quad_planarity_max{suffix}": float(q.max()) if len(q) else 0.0,
            f"quad_planarity_mean{suffix}": float(q.mean()) if len(q) else 0.0}


def planarize_strip_arrays(arrays: dict, max_move: float, tol_rel: float = 1e-7) -> tuple[dict, dict]:
    """The strips stage's arrays with every strip quad made planar (:func:`planarize_quads` over the
    distinct ruling end points, :func:`shared_end_points` at ``tol_rel`` of their bounding diagonal, each
    moving at most ``max_move``): returns ``(updates, metrics)``.  ``updates`` replaces ``ruling_ends``,
    ``ruling_points`` (:func:`moved_polylines`), ``ruling_length``, ``ruling_direction``,
    ``ruling_straightness`` (plus the ruling's larger end move: a bound on the distance of the mesh
    curve to the moved line) and ``strip_planarity``
    (:func:`plane_fit_errors`), and adds ``ruling_end_move (k,2)``; ``metrics``: ``quad_planarity_max`` /
    ``_mean`` (:func:`quad_planarity`) before (``*_before``) and after, ``planarize_move_max`` and the
    quads ``planarize_released`` (needing a larger move, left as they were)."""
    ends = np.asarray(arrays["ruling_ends"], float)
    index, X0, quads = strip_quad_points(arrays, tol_rel)
    res = planarize_quads(X0, quads, max_move)
    new_ends = ends + (res.X - X0)[index] if len(index) else ends.copy()   # exactly ends where nothing moved
    moved = np.linalg.norm(new_ends - ends, axis=2)
    P, ptr = np.asarray(arrays["ruling_points"], float), np.asarray(arrays["ruling_point_ptr"], np.int64)
    points = moved_polylines(P, ptr, ends, new_ends) if len(P) else P
    length = np.linalg.norm(new_ends[:, 1] - new_ends[:, 0], axis=1)
    # the mesh curve's distance to the moved line is at most its distance to the old one plus the
    # larger end move (the segment moves by a blend of the two); traced rulings store only their end
    # points, so the curve itself is not at hand to measure again
    straight = np.asarray(arrays["ruling_straightness"], float) + (moved.max(axis=1) if len(moved) else 0.0)
    plan = np.asarray(arrays["strip_planarity"], float).copy()
    touched = res.move[quads].max(axis=1) > 0 if len(quads) else np.zeros(0, bool)
    plan[touched] = plane_fit_errors(res.X[quads[touched]])
    updates = {
        "ruling_ends": new_ends, "ruling_points": points, "ruling_length": length,
        "ruling_direction": (new_ends[:, 1] - new_ends[:, 0]) / np.maximum(length, 1e-300)[:, None],
        "ruling_straightness": straight, "ruling_end_move": moved,
        "strip_planarity": plan,
    }
    metrics = {
        **quad_planarity_metrics(X0, quads, "_before"), **quad_planarity_metrics(res.X, quads),
        "planarize_move_max": float(res.move.max()) if len(res.move) else 0.0,
        "planarize_released": int(res.released.sum()),
    }
    return updates, metrics
