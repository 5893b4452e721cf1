"""Isotropic remeshing (Botsch–Kobbelt) at a uniform or spatially varying target edge length.

Each iteration splits edges longer than ``4/3 L``, collapses edges shorter than ``4/5 L``, flips
towards valence 6 (:mod:`.edits`), relaxes tangentially and projects back onto the reference
surface (:mod:`.relaxation`). ``L`` is a number or a :class:`SizingField` ``h(x)``;
:func:`edge_length_for_face_count` gives the ``L`` of an equilateral mesh with a given face count.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from pipeline.geometry.remeshing.edits import (collapse_edges, drop_unreferenced, edge_topology, flip_edges,
                                               split_long_edges)
from pipeline.geometry.remeshing.relaxation import (ReferenceSurface, assign_corners, boundary_corners,
                                                    relax_tangential, safe_move)

__all__ = ["SPLIT_ABOVE", "COLLAPSE_BELOW", "edge_length_for_face_count", "SizingField", "isotropic_remesh"]

#: edges longer than ``SPLIT_ABOVE · L`` are split, shorter than ``COLLAPSE_BELOW · L`` collapsed
SPLIT_ABOVE = 4.0 / 3.0
COLLAPSE_BELOW = 4.0 / 5.0


def edge_length_for_face_count(area: float, faces: int) -> float:
    """Edge length ``L`` of an equilateral mesh with ``faces`` triangles on area ``A``:
    ``faces ≈ 4A / (√3 L²)``  ⇒  ``L = sqrt(4A / (√3 faces))``."""
    return math.sqrt(4.0 * area / (math.sqrt(3.0) * max(int(faces), 1)))


class SizingField:
    """Target edge length ``h(x) = min(L, min_s (h_s + g |x - x_s|))``: uniform ``L`` with refined
    spots ``(x_s, h_s)`` and gradation ``g`` (edge length grows by at most ``g`` per unit distance)."""

    def __init__(self, L: float, points=None, sizes=None, gradation: float = 0.35):
        self.L = float(L)
        self.g = float(gradation)
        self.points = np.zeros((0, 3)) if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.sizes = np.zeros(0) if sizes is None else np.minimum(np.asarray(sizes, dtype=np.float64), self.L)
        self._tree = None

    def refined(self, points, sizes) -> "SizingField":
        return SizingField(self.L, np.concatenate([self.points, points]), np.concatenate([self.sizes, sizes]), self.g)

    def scaled(self, factor: float) -> "SizingField":
        return SizingField(self.L * factor, self.points, self.sizes * factor, self.g)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        h = np.full(len(X), self.L)
        if len(self.points) == 0 or len(X) == 0:
            return h
        if self._tree is None:
            self._tree = cKDTree(self.points)
        radius = (self.L - self.sizes.min()) / self.g
        D = cKDTree(X).sparse_distance_matrix(self._tree, radius, output_type="coo_matrix")
        if D.nnz:
            val = self.sizes[D.col] + self.g * D.data
            np.minimum.at(h, D.row, val)
        # exact zero distances are dropped by the sparse matrix: handle coincident points
        d0, j0 = self._tree.query(X)
        z = d0 == 0
        h[z] = np.minimum(h[z], self.sizes[j0[z]])
        return h


def isotropic_remesh(V, F, target_length, iterations: int = 8, reference=None, corner_angle: float = 50.0,
                     corners=None, max_error=None):
    """Botsch–Kobbelt isotropic remeshing at edge length ``L = target_length``.

    Each iteration: split edges > 4/3 L; collapse edges < 4/5 L (without creating edges > 4/3 L,
    flipped faces or topology changes; boundary edges only along the boundary; corners kept);
    flip edges towards valence 6 (4 on the boundary); tangential area-weighted relaxation;
    projection onto ``reference = (V0, F0)`` or a :class:`~.relaxation.ReferenceSurface` (whose
    distance trees are then reused; default: the input), boundary vertices onto the reference
    boundary curve. ``target_length`` is a float or a :class:`SizingField` (adaptive
    ``L(x)``, compared per edge at the mean of its endpoints). ``corners``: optional ``(c,3)``
    corner positions on the reference boundary (default: detected at scale L with turning angle
    > ``corner_angle`` degrees); corner vertices are never removed or moved. ``max_error``
    (absolute length, optional) additionally rejects collapses and flips that move the surface by
    more than that (distance of the removed vertex / old edge to the new faces). Returns ``(V, F)``.
    """
    V = np.asarray(V, dtype=np.float64).copy()
    F = np.asarray(F, dtype=np.int64).copy()
    prebuilt = isinstance(reference, ReferenceSurface)
    if prebuilt:
        V0, F0 = reference.V0, reference.F0
    elif reference is None:
        V0, F0 = V.copy(), F.copy()
    else:
        V0, F0 = np.asarray(reference[0], float), np.asarray(reference[1], np.int64)
    size = target_length if isinstance(target_length, SizingField) else SizingField(float(target_length))
    if corners is None:
        ci = boundary_corners(V0, F0, size.L, corner_angle)
        corners = V0[ci]
    ref = reference if prebuilt else ReferenceSurface(V0, F0)
    V, F, flags = drop_unreferenced(V, F, np.zeros(len(V), dtype=np.int8))
    V, flags = assign_corners(V, F, edge_topology(F, len(V)), corners)

    def high(Vx):
        return SPLIT_ABOVE * size(Vx)

    def short(Vx, Fx, T):
        el = np.linalg.norm(Vx[T.E[:, 0]] - Vx[T.E[:, 1]], axis=1)
        h = size(Vx)
        return el < COLLAPSE_BELOW * 0.5 * (h[T.E[:, 0]] + h[T.E[:, 1]]), el

    for _ in range(int(iterations)):
        for _s in range(3):
            V, F, flags, ns = split_long_edges(V, F, flags, high(V))
            if ns == 0:
                break
        V, F, flags, _ = collapse_edges(V, F, flags, short, high=high, rounds=20, max_error=max_error)
        F, _ = flip_edges(V, F, mode="valence", max_error=max_error)
        T = edge_topology(F, len(V))
        Vr = relax_tangential(V, F, flags, T)
        Vp = ref.project(Vr, T.bvert, flags)
        V = safe_move(V, Vp, F, fallback=ref.project(V, T.bvert, flags))
    return V, F
