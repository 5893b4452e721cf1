"""Per-face, per-corner, per-vertex and per-edge geometric quantities of triangle meshes.

Pure, vectorised numpy functions (no Python loops over elements).  Conventions
(``/work/shared/DESIGN.md``):

* ``V (n,3) float64``, ``F (m,3) int64``, counter-clockwise = outward normal.
* Corner ``i`` of face ``f`` is vertex ``F[f,i]``; per-corner edge quantities in column ``i``
  refer to the edge OPPOSITE corner ``i``, joining ``F[f,(i+1)%3]`` and ``F[f,(i+2)%3]``
  (libigl convention).
* Unique edges come from :func:`pipeline.geometry.core.topology.unique_edges` (``E[:,0] < E[:,1]``).
* Angles are in radians unless a name says degrees.

Equation numbers refer to the thesis in ``/work/shared/reference/smoothness-energies-thesis.txt``.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.topology import (
    as_faces,
    boundary_vertex_mask,
    edge_face_corners_lenient,
    unique_edges,
)

__all__ = [
    "cross",
    "triangle_normals_unnormalized",
    "face_normals_unnormalized",
    "face_normals",
    "face_areas",
    "row_norms",
    "edge_vectors",
    "corner_edge_lengths",
    "triangle_corner_angles",
    "corner_angles",
    "any_angle_below",
    "corner_cotangents",
    "angle_sums",
    "angle_defect",
    "vertex_areas",
    "vertex_normals",
    "vertex_normal_moments",
    "unique_edge_lengths",
    "dihedral_angles",
    "angle_statistics",
]


def _VF(V, F):
    return np.asarray(V, dtype=np.float64), as_faces(F)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product ``a × b`` over the last axis (length 3) of broadcastable arrays:
    ``(a₁b₂ − a₂b₁, a₂b₀ − a₀b₂, a₀b₁ − a₁b₀)``.

    Equal to ``np.cross(a, b)`` bit for bit, without its axis handling, which dominates on the short
    arrays of a tracing step."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def triangle_normals_unnormalized(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Raw normals ``(k,3)`` of the triangles with corners ``A, B, C`` (each ``(k,3)``).

    ``N = (B − A) × (C − A)``, ``|N|`` = twice the area; for triangles that are not (yet) faces
    of a mesh, e.g. the candidate faces of an edge edit.
    """
    return cross(B - A, C - A)


def row_norms(X: np.ndarray) -> np.ndarray:
    """``|x|`` of every row of ``X (k,3)``, as ``np.linalg.norm(X, axis=1)`` bit for bit (the same
    sum of squares in the same order) without its generic reduction."""
    x0, x1, x2 = X[:, 0], X[:, 1], X[:, 2]
    return np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)


def _face_corners(V: np.ndarray, F: np.ndarray):
    """The corner positions ``(A, B, C)`` of the faces, each ``(m,3)`` (``np.take``: several
    times faster than ``V[F[:, i]]``, the same rows)."""
    return tuple(np.take(V, F[:, i], axis=0) for i in range(3))


def face_normals_unnormalized(V, F) -> np.ndarray:
    """Raw (area-weighted) face normals ``(m,3)``.

    ``N_f = (x_b − x_a) × (x_c − x_a)`` for ``F[f] = (a,b,c)``; ``|N_f| = 2 A_f``.
    """
    V, F = _VF(V, F)
    return triangle_normals_unnormalized(*_face_corners(V, F))


def face_normals(V, F) -> np.ndarray:
    """Unit face normals ``(m,3)``: ``N_f / |N_f|`` of :func:`face_normals_unnormalized`.

    The normals ``N_f`` of the thesis, e.g. in (7.4)–(7.5).  Zero-area faces get the zero vector
    (instead of NaN).
    """
    N = face_normals_unnormalized(V, F)
    nrm = row_norms(N)[:, None]
    return np.divide(N, nrm, out=np.zeros_like(N), where=nrm > 0)


def mm_per_unit(V, diagonal_mm: float | None) -> float:
    """Millimetres per mesh unit when the part is ``diagonal_mm`` across its bounding-box diagonal
    (``None``: the mesh is in mm already, 1); a mesh of one point counts as diagonal 1."""
    if diagonal_mm is None:
        return 1.0
    V = np.asarray(V, float)
    return float(diagonal_mm) / (float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) or 1.0)


def face_areas(V, F) -> np.ndarray:
    """Face areas ``(m,)``: ``A_f = ½ |(x_b − x_a) × (x_c − x_a)|``."""
    return 0.5 * row_norms(face_normals_unnormalized(V, F))


def edge_vectors(V, F) -> np.ndarray:
    """Corner edge vectors ``(m,3,3)``: ``[f, i] = x_{F[f,(i+2)%3]} − x_{F[f,(i+1)%3]}``.

    The edge opposite corner ``i``, oriented along the face (a counter-clockwise half-edge).
    """
    V, F = _VF(V, F)
    P = V[F]  # (m,3,3)
    return P[:, [2, 0, 1]] - P[:, [1, 2, 0]]


def corner_edge_lengths(V, F) -> np.ndarray:
    """Edge lengths ``(m,3)``; column ``i`` is the length of the edge opposite corner ``i``
    (between ``F[:,(i+1)%3]`` and ``F[:,(i+2)%3]``), as ``igl.edge_lengths``."""
    return np.linalg.norm(edge_vectors(V, F), axis=2)


def _triangle_sin_cos(A: np.ndarray, B: np.ndarray, C: np.ndarray):
    """``|u × w|`` and ``u · w`` for the two edges ``u, w`` leaving each corner of the triangles
    with corners ``A, B, C`` (each ``(k,3)``); ``(k,3)`` each, column ``i`` for corner ``i``.

    Evaluated corner by corner on ``(k,3)`` arrays (a loop over the three corners, not over
    triangles): faster than one pass over ``(k,3,3)`` arrays, whose fancy-indexed copies and
    reductions over a length-3 last axis cost about a third more, with the same arithmetic.
    """
    X = (A, B, C)
    s = np.empty((len(A), 3))
    c = np.empty((len(A), 3))
    for i in range(3):
        p = X[i]
        u = X[(i + 1) % 3] - p  # corner -> next vertex
        w = X[(i + 2) % 3] - p  # corner -> previous vertex
        s[:, i] = row_norms(cross(u, w))
        c[:, i] = np.einsum("ij,ij->i", u, w)
    return s, c


def _corner_sin_cos(V, F):
    """:func:`_triangle_sin_cos` of the faces of ``(V, F)``, ``(m,3)`` each."""
    V, F = _VF(V, F)
    return _triangle_sin_cos(*_face_corners(V, F))


def triangle_corner_angles(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Corner angles ``(k,3)`` of the triangles with corners ``A, B, C`` (each ``(k,3)``; column 0
    is the angle at ``A``), by the formula of :func:`corner_angles`; for triangles that are not
    (yet) faces of a mesh, e.g. the candidate faces of an edge edit."""
    s, c = _triangle_sin_cos(A, B, C)
    return np.arctan2(s, c)


def corner_angles(V, F) -> np.ndarray:
    """Interior corner angles ``θ (m,3)`` in radians, column ``i`` the angle at ``F[:,i]``.

    ``θ_i = atan2(|u × w|, u · w)`` with ``u, w`` the two edges leaving the corner — accurate for
    needle and cap triangles, unlike ``acos`` of the normalised dot product.  These are the tip
    angles ``θ_v^f`` of (6.11)/(7.1) and the weights of (7.4)–(7.5).  A degenerate corner with a
    zero-length edge gets angle 0.
    """
    s, c = _corner_sin_cos(V, F)
    return np.arctan2(s, c)


def any_angle_below(V, F, threshold: float) -> bool:
    """True if some corner angle of ``(V, F)`` is below ``threshold`` (radians, ``0 < threshold < π/2``).

    The same test as ``(corner_angles(V, F) < threshold).any()`` with one cross product per face
    and no ``arctan2``: with ``s = |u × w| = 2A`` and ``c_i = u_i · w_i`` at corner ``i``,
    ``θ_i < thr  ⇔  c_i > 0 and s² < tan²(thr) c_i²``; a zero-area face always has a zero angle.
    About 4× cheaper than :func:`corner_angles`, for tests that run after every step of a flow.
    NaN coordinates compare false.
    """
    V, F = _VF(V, F)
    if F.size == 0:
        return False
    a, b, c = _face_corners(V, F)
    e0, e1, e2 = b - a, c - b, a - c
    n = cross(e0, e1)
    s2 = np.einsum("ij,ij->i", n, n)
    t2 = np.tan(threshold) ** 2
    bad = s2 == 0.0
    for u, w in ((e0, e2), (e1, e0), (e2, e1)):
        ci = -np.einsum("ij,ij->i", u, w)
        bad |= (ci > 0.0) & (s2 < t2 * ci * ci)
    return bool(bad.any())


def corner_cotangents(V, F) -> np.ndarray:
    """``cot θ (m,3)`` per corner, ``= (u · w) / |u × w|`` (``inf``-free: 0 where the face is
    degenerate).  Column ``i`` multiplies the edge opposite corner ``i`` in the cotan Laplacian."""
    s, c = _corner_sin_cos(V, F)
    return np.divide(c, s, out=np.zeros_like(c), where=s > 0)


def angle_sums(V, F, n: int | None = None, angles: np.ndarray | None = None) -> np.ndarray:
    """Angle sum ``t_v = Σ_{f ∋ v} θ_v^f`` at each vertex ``(n,)`` (0 for unreferenced)."""
    V, F = _VF(V, F)
    n = len(V) if n is None else n
    th = corner_angles(V, F) if angles is None else angles
    return np.bincount(F.ravel(), weights=np.asarray(th, dtype=np.float64).ravel(),
                       minlength=n).astype(np.float64)


def angle_defect(
    V,
    F,
    angles: np.ndarray | None = None,
    boundary_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Angle defect ``(n,)``: ``κ_v = 2π − Σ_{f ∋ v} θ_v^f`` (6.11)/(7.1) at interior vertices.

    Boundary vertices get 0 (thesis §6.3.2: the "most developable" extension), unreferenced
    vertices 0 as well.  Unlike ``igl.gaussian_curvature`` (which returns ``2π − Σθ`` at boundary
    vertices too).  Gauss–Bonnet on a closed surface: ``Σ_v κ_v = 2π χ``.
    ``angles``/``boundary_mask`` may be passed in when already computed.
    """
    V, F = _VF(V, F)
    n = len(V)
    t = angle_sums(V, F, n, angles)
    referenced = np.bincount(F.ravel(), minlength=n) > 0
    bmask = boundary_vertex_mask(F, n) if boundary_mask is None else np.asarray(boundary_mask)
    K = 2.0 * np.pi - t
    K[~referenced | bmask] = 0.0
    return K


def vertex_areas(V, F, kind: str = "voronoi") -> np.ndarray:
    """Per-vertex areas ``(n,)`` (the diagonal of the lumped mass matrix).

    * ``"barycentric"``: ``A_v = Σ_{f ∋ v} A_f / 3``.
    * ``"voronoi"``: mixed Voronoi area of Meyer, Desbrun, Schröder & Barr (2003): in a
      non-obtuse triangle corner ``i`` gets ``⅛ (l_j² cot θ_j + l_k² cot θ_k)`` where ``l_j`` is
      the length of the edge opposite corner ``j`` (so ``l_j``, ``l_k`` are the two edges at
      ``i``); in an obtuse triangle the obtuse corner gets ``A_f/2`` and the others ``A_f/4``.
      Agrees with ``igl.massmatrix(..., MASSMATRIX_TYPE_VORONOI)``.

    Both sum to the total surface area.
    """
    V, F = _VF(V, F)
    n = len(V)
    if kind == "barycentric":
        A = face_areas(V, F)
        return np.bincount(F.ravel(), weights=np.repeat(A / 3.0, 3), minlength=n).astype(float)
    if kind != "voronoi":
        raise ValueError(f"vertex_areas kind must be 'barycentric' or 'voronoi', got {kind!r}")
    # One pass over the corner edges e_i (opposite corner i): l_i² = e_i·e_i, the corner cosine
    # numerator u·w = −e_j·e_k, and |u × w| = 2A_f at every corner, so cot θ_i = −e_j·e_k / (2A_f).
    x0, x1, x2 = _face_corners(V, F)
    e = (x2 - x1, x0 - x2, x1 - x0)
    dot = lambda a, b: np.einsum("ij,ij->i", a, b)  # noqa: E731
    l2 = np.stack([dot(e[0], e[0]), dot(e[1], e[1]), dot(e[2], e[2])], axis=1)
    c = -np.stack([dot(e[1], e[2]), dot(e[2], e[0]), dot(e[0], e[1])], axis=1)   # |u||w| cos θ_i
    A = 0.5 * row_norms(cross(e[1], e[2]))
    inv = np.divide(1.0, 16.0 * A, out=np.zeros_like(A), where=A > 0)
    j, k = [1, 2, 0], [2, 0, 1]
    cotan_part = (l2[:, j] * c[:, j] + l2[:, k] * c[:, k]) * inv[:, None]   # ⅛ Σ l² cot θ
    obtuse = c < 0  # θ > π/2  ⇔  u · w < 0
    tri_obtuse = obtuse.any(axis=1, keepdims=True)
    fallback = np.where(obtuse, A[:, None] / 2.0, A[:, None] / 4.0)
    Ac = np.where(tri_obtuse, fallback, cotan_part)
    return np.bincount(F.ravel(), weights=Ac.ravel(), minlength=n).astype(np.float64)


def vertex_normals(V, F, weighting: str = "area") -> np.ndarray:
    """Unit vertex normals ``(n,3)``: normalised ``Σ_{f ∋ v} w_f N_f`` over unit face normals.

    ``weighting="area"``: ``w_f = A_f`` (the area-weighted normal ``N_v`` used by the enhanced
    covariance energy, (7.6)); ``"angle"``: ``w_f = θ_v^f``; ``"uniform"``: ``w_f = 1``.
    Unreferenced vertices get the zero vector.
    """
    V, F = _VF(V, F)
    n = len(V)
    if weighting == "area":
        w = np.repeat(face_normals_unnormalized(V, F)[:, None, :], 3, axis=1)
    elif weighting == "angle":
        w = corner_angles(V, F)[:, :, None] * face_normals(V, F)[:, None, :]
    elif weighting == "uniform":
        w = np.repeat(face_normals(V, F)[:, None, :], 3, axis=1)
    else:
        raise ValueError(f"weighting must be 'area', 'angle' or 'uniform', got {weighting!r}")
    idx = F.ravel()
    w = w.reshape(-1, 3)
    N = np.stack([np.bincount(idx, weights=w[:, d], minlength=n) for d in range(3)], axis=1)
    nrm = row_norms(N)[:, None]
    return np.divide(N, nrm, out=np.zeros_like(N), where=nrm > 0)


def vertex_normal_moments(V, F, weighting: str = "area", normals: np.ndarray | None = None) -> np.ndarray:
    """``(n,3,3)``: the weighted second moment of the unit face normals around each vertex,
    ``M_v = Σ_{f∋v} w_f N_f N_fᵀ / Σ_{f∋v} w_f`` — the normal covariance matrix of (7.5), uncentred.

    Its smallest eigenvalue is the squared RMS distance of the star's normals to the best-fit plane
    through the origin (a great circle of the Gauss sphere); it is 0 exactly for a hinge (Theorem
    7.1). ``weighting="area"``: ``w_f = A_f``; ``"angle"``: ``w_f = θ_v^f`` (as in (7.5)).
    ``normals``: the unit face normals, when already computed. Unreferenced vertices get 0.
    """
    V, F = _VF(V, F)
    N = face_normals(V, F) if normals is None else normals
    if weighting == "area":
        w = np.repeat(face_areas(V, F)[:, None], 3, axis=1)
    elif weighting == "angle":
        w = corner_angles(V, F)
    else:
        raise ValueError(f"weighting must be 'area' or 'angle', got {weighting!r}")
    outer = (N[:, :, None] * N[:, None, :]).reshape(-1, 9)
    n = len(V)
    corners = F.T.ravel()           # corner 0 of every face, then corner 1, then 2
    wc = w.T.ravel()
    weighted = np.tile(outer, (3, 1)) * wc[:, None]
    T = np.stack([np.bincount(corners, weights=weighted[:, j], minlength=n) for j in range(9)], axis=1)
    total = np.bincount(corners, weights=wc, minlength=n)
    return (T / np.maximum(total, 1e-300)[:, None]).reshape(n, 3, 3)


def unique_edge_lengths(V, E) -> np.ndarray:
    """Lengths ``(ne,)`` of edges ``E (ne,2)``: ``|x_{E[e,1]} − x_{E[e,0]}|``."""
    V = np.asarray(V, dtype=np.float64)
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    return np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)


def dihedral_angles(V, F, edges=None, edge_faces=None, normals=None) -> np.ndarray:
    """Signed dihedral (bending) angle per unique edge of ``unique_edges(F)``, ``(ne,)``.

    For edge ``e = (a, b)``, ``a < b``, with face ``f0`` traversing ``a → b`` and ``f1`` traversing
    ``b → a`` (:func:`pipeline.geometry.core.topology.edge_faces`), unit normals ``N0, N1`` and unit edge
    direction ``t = (x_b − x_a)/|x_b − x_a|``:

        ``φ_e = atan2(t · (N0 × N1), N0 · N1)``  in ``(−π, π]``,

    the angle between the face normals — 0 for a flat edge, positive for a convex ("mountain")
    edge of an outward-oriented (counter-clockwise) surface, negative for a valley.  Boundary
    edges (and edges of degenerate faces) get 0.  ``edges = unique_edges(F)``, ``edge_faces`` and
    unit face ``normals`` may be passed in when already computed.  The edges with nonzero φ are the ones shaded in
    the thesis figures of §7.1 (e.g. Fig. 7.18).
    """
    V, F = _VF(V, F)
    E, fe = unique_edges(F) if edges is None else edges
    faces = edge_face_corners_lenient(F, (E, fe))[0] if edge_faces is None else edge_faces
    out = np.zeros(len(E))
    inner = (faces[:, 0] >= 0) & (faces[:, 1] >= 0)
    if not inner.any():
        return out
    N = face_normals(V, F) if normals is None else normals
    n0 = N[faces[inner, 0]]
    n1 = N[faces[inner, 1]]
    t = V[E[inner, 1]] - V[E[inner, 0]]
    tl = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.divide(t, tl, out=np.zeros_like(t), where=tl > 0)
    s = np.einsum("ij,ij->i", t, np.cross(n0, n1))
    c = np.einsum("ij,ij->i", n0, n1)
    out[inner] = np.arctan2(s, c)
    return out


def angle_statistics(V, F) -> dict[str, float]:
    """Corner-angle quality summary, in DEGREES: keys ``min``, ``mean``, ``max`` (corner angle)
    and ``share_30_90``, the fraction of corner angles in ``[30°, 90°]``.  Empty mesh → NaN / 0.
    (The mean is always 60° for a triangle mesh; it is kept for reports.)"""
    th = np.degrees(corner_angles(V, F)).ravel()
    if th.size == 0:
        nan = float("nan")
        return {"min": nan, "mean": nan, "max": nan, "share_30_90": 0.0}
    return {
        "min": float(th.min()),
        "mean": float(th.mean()),
        "max": float(th.max()),
        "share_30_90": float(np.mean((th >= 30.0) & (th <= 90.0))),
    }
