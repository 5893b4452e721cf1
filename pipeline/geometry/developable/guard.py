"""The fold guard: the test that rejects a trial point of a line search when it turns a face too far
or folds the surface over. The flow's line searches use the face-turn test only (``check_folds``
off); the snap turns the fold test on, so no snap step folds an edge past 150° (why the flow does
not: docs/decisions.md, Develop).

The covariance energies (7.5) see a face only through the line N_f N_fᵀ, so N_f → −N_f costs nothing:
left alone the flow turns small faces inside out and folds thin features (ears, horns) flat onto
themselves. A *fold* is an interior edge whose two faces turn by more than 150° (N_f · N_g < cos 150°):
a sheet doubling back on itself, not a crease a fabricator can bend.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.quantities import face_normals
from pipeline.geometry.core.topology import edge_faces
from pipeline.geometry.remeshing.small_angles import FOLD_DEG

__all__ = ["FOLD_DEG", "interior_edge_faces", "edge_turn_cos", "FoldGuard"]

#: an interior edge whose faces turn by more than this (degrees) is folded over


def interior_edge_faces(F: np.ndarray) -> np.ndarray:
    """``(k,2)``: the two faces of every interior edge (in the order of ``unique_edges``)."""
    ef = edge_faces(F)
    return ef[(ef >= 0).all(axis=1)]


def edge_turn_cos(N: np.ndarray, ef: np.ndarray) -> np.ndarray:
    """``(k,)``: N_f · N_g for the unit face normals ``N (m,3)`` of each face pair in ``ef (k,2)``."""
    a, b = N[ef[:, 0]], N[ef[:, 1]]
    return (a * b).sum(axis=1)


class FoldGuard:
    """Rejects trial points of a flow step that turn a face or fold the surface over.

    ``set(x)`` records the face normals at the start of the step (x: the flattened positions (3n,));
    ``ok(x)`` is False when a face normal turned by more than ``max_turn_deg`` since then, or, with
    ``check_folds``, when an interior edge folds over (:data:`FOLD_DEG`) that was not folded at
    ``set``. The flow's objective gives a rejected trial E = +∞, so the weak-Wolfe search bisects back.
    """

    def __init__(self, F: np.ndarray, max_turn_deg: float, check_folds: bool = False):
        self.F = F
        self.ef = interior_edge_faces(F)
        self.cos_turn = float(np.cos(np.radians(max_turn_deg)))
        self.cos_fold = float(np.cos(np.radians(FOLD_DEG)))
        self.check_folds = check_folds
        self.N = None
        self.folded = None

    def set(self, x: np.ndarray) -> None:
        """Take ``x (3n,)`` as the start of the step."""
        self.N = face_normals(x.reshape(-1, 3), self.F)
        if self.check_folds:
            self.folded = edge_turn_cos(self.N, self.ef) < self.cos_fold

    def new_folds(self, N: np.ndarray) -> np.ndarray:
        """``(k,) bool`` over ``self.ef``: edges folded over under the face normals ``N (m,3)`` that
        were not at :meth:`set` (needs ``check_folds``)."""
        return (edge_turn_cos(N, self.ef) < self.cos_fold) & ~self.folded

    def ok(self, x: np.ndarray) -> bool:
        """Whether the trial point ``x (3n,)`` is acceptable."""
        N = face_normals(x.reshape(-1, 3), self.F)
        if np.any((N * self.N).sum(axis=1) < self.cos_turn):
            return False
        return not (self.check_folds and np.any(self.new_folds(N)))
