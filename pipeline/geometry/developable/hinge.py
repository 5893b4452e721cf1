"""The hinge condition of a vertex star and how far a star is from it (thesis Definition 7.2,
Theorem 7.1: an embedded star is a hinge if and only if its face normals lie in a common plane
through the origin, i.e. on one great circle of the Gauss sphere).

For a star St(v) with unit face normals N_f and areas A_f, the area-weighted normal second moment
M_v = Σ_f A_f N_f N_fᵀ / Σ_f A_f has smallest eigenvalue λ_v = min_{|u|=1} Σ_f w_vf (u·N_f)² with
w_vf = A_f / Σ A (the covariance energy (7.4) with area weights): the squared RMS distance of the
normals to the best-fit great circle, whose pole u_v is the ruling direction of the star. A vertex
is *hinged* when λ_v < 1e-4 (about 0.6° RMS) and *flat* when |K_v| < 1e-3; the hinge-DAF is the
area share of interior vertices that are both.

The residuals r_vf = u_v·N_f (u_v held at the current best fit) are smooth in the positions and
vanish exactly on hinges; :func:`star_plane_residuals` returns them with their sparse Jacobian for
the Gauss–Newton finish (:mod:`.hinge_finish`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from pipeline.geometry.core.quantities import angle_defect, face_normals_unnormalized, row_norms, vertex_areas
from pipeline.geometry.core.topology import vertex_rings
from pipeline.geometry.developable.defect import interior_vertex_mask
from pipeline.geometry.developable.kernels import (area_normal_moments, smallest_eigenpairs3, star_plane_rows,
                                                   triangle_frames)

__all__ = ["HINGE_LAMBDA", "FLAT_K", "REGION_MIN_VERTICES", "SURFACE_LAMBDA", "SURFACE_MIN_VERTICES", "star_planes",
           "hinge_mask", "hinge_daf", "developable_region", "ring_planes", "developable_surface_region",
           "StarPlaneResiduals", "star_plane_residuals"]

#: a star is hinged when its normals' squared RMS distance to a great circle is below this (≈ 0.6°)
HINGE_LAMBDA = 1e-4
#: a vertex is flat when its angle defect (7.1) is below this (rad), as for DAF
FLAT_K = 1e-3
#: a developable region holds at least this many vertices: a disk three rings wide on a regular mesh
#: (1 + 6 + 12 + 18); fewer are chance alignments of a curved triangulation
REGION_MIN_VERTICES = 37
#: the normals of the faces within two rings of a vertex of a developable surface lie within this
#: (squared RMS, ≈ 1.8°) of a great circle however it is triangulated
SURFACE_LAMBDA = 1e-3
#: a developable-surface region holds at least this many vertices, a disk five rings wide on a regular
#: mesh (1 + 6 + … + 30): room for rulings several edges long
SURFACE_MIN_VERTICES = 91


def star_planes(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(λ (n,), u (n,3))``: the smallest eigenvalue of each star's area-weighted normal second
    moment and its unit eigenvector (the pole of the best-fit great circle, sign arbitrary), by the
    energies' cyclic Jacobi solver (:func:`~.kernels.smallest_eigenpairs3`; ~10× faster than a
    batched LAPACK ``eigh``). The moments are
    :func:`~pipeline.geometry.core.quantities.vertex_normal_moments` (``weighting="area"``), bit for
    bit, summed in one compiled pass (:func:`~.kernels.area_normal_moments`)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    nf = face_normals_unnormalized(V, F)
    length = row_norms(nf)
    N = np.divide(nf, length[:, None], out=np.zeros_like(nf), where=length[:, None] > 0)
    return _planes_of_moments(area_normal_moments(F, N, 0.5 * length, len(V)))


def _planes_of_moments(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(λ (n,), u (n,3))`` of the moments ``M (n,3,3)``: the smallest eigenpairs, λ clipped at 0."""
    lam, u = smallest_eigenpairs3(M)
    return np.maximum(lam, 0.0), u


def hinge_mask(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(n,) bool``: interior vertices that are flat (|K| < FLAT_K) and hinged (λ < HINGE_LAMBDA)."""
    lam, _ = star_planes(V, F)
    flat = np.abs(angle_defect(V, F)) < FLAT_K
    return interior_vertex_mask(F, len(V)) & flat & (lam < HINGE_LAMBDA)


def hinge_daf(V: np.ndarray, F: np.ndarray) -> float:
    """Hinge-DAF: the barycentric-area share of the interior vertices that are flat and hinged
    (:func:`hinge_mask`); 1 when there is no interior vertex."""
    interior = interior_vertex_mask(F, len(V))
    A = vertex_areas(V, F, kind="barycentric")
    total = A[interior].sum()
    return float(A[hinge_mask(V, F)].sum() / total) if total > 0 else 1.0


def developable_region(V: np.ndarray, F: np.ndarray, min_vertices: int = REGION_MIN_VERTICES) -> np.ndarray:
    """``(n,) bool``: the vertices inside developable regions of ``(V, F)``. A vertex is inside when it
    and all its neighbours are flat and hinged (:func:`hinge_mask`), so the faces around it are exactly
    developable; a region is a connected set of such vertices (joined by edges) of at least
    ``min_vertices``. Scattered vertices that pass the test by chance on a curved mesh are left out."""
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    hinged = hinge_mask(V, F)
    a, b = _edge_pairs(F)
    unhinged_neighbours = np.bincount(a, weights=~hinged[b], minlength=n) + np.bincount(b, weights=~hinged[a], minlength=n)
    return _large_components(hinged & (unhinged_neighbours == 0), a, b, min_vertices)


def ring_planes(V: np.ndarray, F: np.ndarray, rings: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``(λ (n,), u (n,3))`` of :func:`star_planes` over the faces within ``rings`` vertex rings of each
    vertex instead of its star (``rings`` 1: the star): how far the normals of a whole neighbourhood
    are from one great circle, and its pole."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n, m = len(V), len(F)
    nf = face_normals_unnormalized(V, F)
    length = row_norms(nf)
    N = np.divide(nf, length[:, None], out=np.zeros_like(nf), where=length[:, None] > 0)
    reach = vertex_rings(F, n, rings - 1) if rings > 1 else sp.identity(n, format="csr")
    touches = sp.csr_matrix((np.ones(3 * m), (F.ravel(), np.repeat(np.arange(m), 3))), shape=(n, m))
    inside = reach @ touches
    inside.data[:] = 1.0       # each face of the neighbourhood once
    area = 0.5 * length
    moments = inside @ (area[:, None] * (N[:, :, None] * N[:, None, :]).reshape(m, 9))
    total = np.maximum(inside @ area, 1e-300)
    return _planes_of_moments(np.ascontiguousarray((moments / total[:, None]).reshape(n, 3, 3)))


def developable_surface_region(V: np.ndarray, F: np.ndarray,
                               min_vertices: int = SURFACE_MIN_VERTICES) -> np.ndarray:
    """``(n,) bool``: the vertices where ``(V, F)`` approximates a developable surface (a cylinder, a
    cone, a plane), hinged or not: the normals of the faces within two rings lie within
    ``SURFACE_LAMBDA`` of a great circle (:func:`ring_planes`), in connected regions of at least
    ``min_vertices``. An isotropic triangulation of a cylinder is such a region although few of its
    stars are hinges (Lemma 7.1 asks for edges along the rulings)."""
    F = np.asarray(F, dtype=np.int64)
    lam, _ = ring_planes(V, F, 2)
    a, b = _edge_pairs(F)
    return _large_components(lam < SURFACE_LAMBDA, a, b, min_vertices)


def _edge_pairs(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two ends of every face side (each interior edge twice)."""
    a, b = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]).T
    return a, b


def _large_components(mask: np.ndarray, a: np.ndarray, b: np.ndarray, min_vertices: int) -> np.ndarray:
    """``mask`` less its connected parts (over the edges ``(a, b)`` between masked vertices) of fewer
    than ``min_vertices`` vertices."""
    n = len(mask)
    both = mask[a] & mask[b]
    graph = sp.coo_matrix((np.ones(int(both.sum())), (a[both], b[both])), shape=(n, n))
    _, label = sp.csgraph.connected_components(graph, directed=False)
    size = np.bincount(label[mask], minlength=n)
    return mask & (size[label] >= min_vertices)


class StarPlaneResiduals(NamedTuple):
    """The hinge residuals of the active vertices' stars, one row per (vertex v, face f ∋ v):
    ``r = u_v·N_f``, weights ``w = A_f / Σ_{St(v)} A`` (so λ_v = Σ_f w r²), ``J (rows × 3n)`` the
    Jacobian of r in the positions with u_v held fixed, and ``lam (n,)`` every vertex's λ."""

    r: np.ndarray
    w: np.ndarray
    J: sp.csr_matrix
    lam: np.ndarray


def star_plane_residuals(X: np.ndarray, F: np.ndarray, active: np.ndarray,
                         planes: tuple[np.ndarray, np.ndarray] | None = None) -> StarPlaneResiduals:
    """:class:`StarPlaneResiduals` of the vertices in ``active (n,) bool``; ``planes``: the
    ``(λ, u)`` of :func:`star_planes` at ``X``, when already computed (the finish's line search
    evaluated them at the accepted trial).

    With n_f = e1 × e2 (e1 = x_b − x_a, e2 = x_c − x_a), N_f = n_f/|n_f|: ∂r/∂n_f = (u − r N_f)/|n_f|
    =: g, hence ∇_b r = e2 × g, ∇_c r = g × e1, ∇_a r = −∇_b r − ∇_c r."""
    n = len(X)
    X = np.ascontiguousarray(X, dtype=np.float64)
    Fc = np.ascontiguousarray(F, dtype=np.int64)
    e1, e2, N, length = triangle_frames(X, Fc)
    lam, U = _planes_of_moments(area_normal_moments(Fc, N, 0.5 * length, n)) if planes is None else planes
    r, w, blocks, cols = star_plane_rows(Fc, np.ascontiguousarray(active, dtype=np.bool_), np.ascontiguousarray(U),
                                         e1, e2, N, length)
    k = len(r)
    # nine entries a row (the face's three vertices × three coordinates, in face order), built in
    # CSR directly: no duplicates, so no conversion is needed
    indices = (cols.astype(np.int64)[:, :, None] + np.arange(3)).reshape(-1)
    J = sp.csr_matrix((blocks.reshape(-1), indices, np.arange(0, 9 * k + 1, 9)), shape=(k, 3 * n))
    return StarPlaneResiduals(r=r, w=w, J=J, lam=lam)
