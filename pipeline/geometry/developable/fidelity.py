"""The fidelity pull of the develop flow: closest-point correspondences to the stage input
(:class:`Anchor`, refreshed every few steps) and the two one-sided terms of the symmetric pull,
each ``(E, G (n,3))``: flowed vertices towards the input surface (:func:`surface_pull`) and input
vertices' nearest flowed vertices towards them (:func:`input_pull`). Distances up to a tolerance δ
are free; beyond it the pull is quadratic in the excess. The free band is there because the input is
not developable. Where it already is, the band only lets the flow crumple it, so with
``keep_developable`` it shrinks: to 0 in the input's developable regions (flat, hinged stars,
:func:`~.hinge.developable_region`, e.g. the faces of a box), and to the triangulation's own sagitta
(:func:`sagitta`) where the input approximates a developable surface with stars that are not hinges
(:func:`~.hinge.developable_surface_region`, e.g. an isotropic mesh of a cylinder): what the flow needs
to make its stars hinges and no more.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.geometry.core.quantities import dihedral_angles, row_norms, vertex_areas
from pipeline.geometry.core.topology import edge_faces, unique_edges
from pipeline.geometry.developable.hinge import developable_region, developable_surface_region
from pipeline.geometry.developable.penalties import add_rows

__all__ = ["Anchor", "sagitta", "input_tolerances", "surface_pull", "input_pull", "pull_gauss_newton"]


def sagitta(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(n,)``: ℓ_v² κ_v / 8, how far the faces around each vertex lie from a smooth surface through
    their vertices that bends as they do (the sagitta of a chord ℓ on a circle of curvature κ):
    ℓ_v the mean length of the edges at v, κ_v the largest |dihedral angle| over the distance
    between the two faces' centroids among its interior edges (0 on a plane)."""
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    edges = unique_edges(F)
    E = edges[0]
    ef = edge_faces(F, edges)
    inner = (ef >= 0).all(axis=1)
    centroid = V[F].mean(axis=1)
    gap = row_norms(centroid[ef[inner, 0]] - centroid[ef[inner, 1]])
    kappa = np.abs(dihedral_angles(V, F, edges=edges, edge_faces=ef))[inner] / np.maximum(gap, 1e-300)
    largest = np.zeros(n)
    np.maximum.at(largest, E[inner, 0], kappa)
    np.maximum.at(largest, E[inner, 1], kappa)
    length = row_norms(V[E[:, 1]] - V[E[:, 0]])
    mean = (np.bincount(E[:, 0], length, n) + np.bincount(E[:, 1], length, n)) / np.maximum(np.bincount(E.ravel(), minlength=n), 1)
    return mean ** 2 * largest / 8.0


def input_tolerances(V0: np.ndarray, F0: np.ndarray, tolerance: float, keep_developable: bool) -> np.ndarray:
    """``(n0,)``: each input vertex's free distance: ``tolerance``; with ``keep_developable``, at most
    :func:`sagitta` on a developable surface and 0 in a developable region (module docstring)."""
    band = np.full(len(V0), float(tolerance))
    if keep_developable:
        surface = developable_surface_region(V0, F0)
        band[surface] = np.minimum(band[surface], sagitta(V0, F0)[surface])
        band[developable_region(V0, F0)] = 0.0
    return band


class Anchor:
    """Fidelity correspondences, refreshed by the caller every few steps (a closest-point query
    costs about three energy evaluations): for every flowed vertex the closest point ``P (n,3)`` of
    the stage input (pulls the result onto the input), and for every input vertex the nearest
    flowed vertex ``reverse (n0,)`` (pulls the result out to input regions it has left, e.g.
    concavities the flow bridged — the other half of the symmetric Hausdorff distance).

    Inputs: ``distance``, a :class:`~pipeline.geometry.core.distance.MeshDistance` of the input;
    ``tolerance`` δ (the free distance); the input ``V0 (n0,3)``, ``F0``; ``keep_developable``: a
    smaller band where the input is already developable. ``w0 (n0,)``: the input's barycentric vertex
    areas over their sum, the weights of :func:`input_pull`; ``input_tolerance (n0,)``: each input
    vertex's δ (:func:`input_tolerances`); ``flowed_tolerance (n,)``: each flowed vertex's δ, that of
    the input vertex nearest to its closest point.
    """

    def __init__(self, distance, tolerance: float, V0: np.ndarray, F0: np.ndarray, keep_developable: bool = False):
        self.distance, self.P = distance, None
        self.V0 = V0
        A0 = vertex_areas(V0, F0, kind="barycentric")
        self.w0 = A0 / A0.sum()
        self.reverse = None
        self.input_tolerance = input_tolerances(V0, F0, tolerance, keep_developable)
        self._input_tree = cKDTree(V0)
        self.flowed_tolerance = None

    def refresh(self, X: np.ndarray) -> None:
        """Recompute both correspondences for the flowed vertices ``X (n,3)``."""
        self.renumber(X, self.distance.query(X)[0])

    def renumber(self, X: np.ndarray, P: np.ndarray) -> None:
        """After a remeshing step that changed the vertices to ``X (n',3)``: take ``P (n',3)``, the
        closest points carried over from each new vertex's old counterpart, and find the input
        vertices' nearest flowed vertices anew (a k-d tree query, a fraction of a closest-point
        query on the input surface)."""
        self.P = P
        self.reverse = cKDTree(X).query(self.V0)[1]
        self.flowed_tolerance = self.input_tolerance[self._input_tree.query(P)[1]]


def surface_pull(X: np.ndarray, F: np.ndarray, weight: float, anchor: Anchor):
    """w Σ_v A_v (|x_v − p_v| − δ_v)₊² / ΣA with p_v = ``anchor.P[v]``, δ_v =
    ``anchor.flowed_tolerance[v]`` and the barycentric areas A of ``(X, F)``, p and A held fixed in
    the gradient ∇_v = 2 w A_v/ΣA (d_v − δ_v)₊ (x_v − p_v)/d_v.
    Returns (E, G (n,3))."""
    A = vertex_areas(X, F, kind="barycentric")
    w = weight * A / A.sum()
    D = X - anchor.P
    d = row_norms(D)
    excess = np.maximum(d - anchor.flowed_tolerance, 0.0)
    return float(w @ (excess ** 2)), (2.0 * w * excess / np.maximum(d, 1e-300))[:, None] * D


def input_pull(X: np.ndarray, weight: float, anchor: Anchor):
    """w Σ_i w0_i (|x_r(i) − p_i| − δ_i)₊² over the input vertices p_i (``anchor.V0``, weights
    ``anchor.w0``, tolerances δ_i = ``anchor.input_tolerance[i]``) and their nearest flowed vertices
    r(i) = ``anchor.reverse[i]``; the gradient gathers on the flowed vertices x_r(i). Returns (E, G (n,3))."""
    D = X[anchor.reverse] - anchor.V0
    d = row_norms(D)
    excess = np.maximum(d - anchor.input_tolerance, 0.0)
    w = weight * anchor.w0
    G = np.zeros_like(X)
    add_rows(G, anchor.reverse, (2.0 * w * excess / np.maximum(d, 1e-300))[:, None] * D)
    return float(w @ (excess ** 2)), G


def pull_gauss_newton(X: np.ndarray, F: np.ndarray, weight: float, anchor: Anchor):
    """The two pulls of :func:`surface_pull` and :func:`input_pull` as a Gauss–Newton model, halved:
    ``(E, H (n,3,3), g (n,3))`` with E = ½ (surface_pull + input_pull) energy, g its gradient and H
    the per-vertex blocks Σ c d̂ d̂ᵀ over the active (beyond-tolerance) pulls, d̂ the unit pull
    direction — the fidelity rows of a least-squares solve."""
    n = len(X)
    A = vertex_areas(X, F, kind="barycentric")
    c = weight * A / A.sum()
    D = X - anchor.P
    d = row_norms(D)
    ex = np.maximum(d - anchor.flowed_tolerance, 0.0)
    u = D / np.maximum(d, 1e-300)[:, None]
    E = 0.5 * float(c @ ex ** 2)
    g = (c * ex)[:, None] * u
    H = ((c * (ex > 0))[:, None, None] * u[:, :, None] * u[:, None, :]).reshape(n, 9)
    D2 = X[anchor.reverse] - anchor.V0
    d2 = row_norms(D2)
    ex2 = np.maximum(d2 - anchor.input_tolerance, 0.0)
    u2 = D2 / np.maximum(d2, 1e-300)[:, None]
    c2 = weight * anchor.w0
    E += 0.5 * float(c2 @ ex2 ** 2)
    add_rows(g, anchor.reverse, (c2 * ex2)[:, None] * u2)
    add_rows(H, anchor.reverse, ((c2 * (ex2 > 0))[:, None, None] * u2[:, :, None] * u2[:, None, :]).reshape(-1, 9))
    return E, H.reshape(n, 3, 3), g
