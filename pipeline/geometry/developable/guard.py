"""The fold guard of the flow's line searches."""

from __future__ import annotations

import numpy as np


class FoldGuard:
    """Rejects flow steps that flip a face or fold the surface over (line-search trials only).

    The covariance energies see a face only through the line N_f N_fᵀ, so N_f → −N_f costs
    nothing: left alone the flow turns small faces inside out and folds thin features (ears,
    horns) flat onto themselves. A trial point x is rejected (treated as E = +∞, so the weak-Wolfe
    search bisects back) when a face normal turned by more than ``max_turn_deg`` since the start
    of the step, or an interior edge folds (its faces turn by more than 150°) that did not
    already.
    """

    def __init__(self, F: np.ndarray, max_turn_deg: float):
        from pipeline.geometry.core.topology import edge_faces

        self.F = F
        ef = edge_faces(F)
        self.ef = ef[(ef >= 0).all(axis=1)]
        self.cos_turn = float(np.cos(np.radians(max_turn_deg)))
        self.cos_fold = float(np.cos(np.radians(150.0)))
        self.N = None
        self.folded = None
        self.check_folds = False

    def _normals(self, X):
        from pipeline.geometry.core.quantities import face_normals

        return face_normals(X, self.F)

    def edge_cos(self, N):
        a, b = N[self.ef[:, 0]], N[self.ef[:, 1]]
        return (a * b).sum(axis=1)

    def set(self, x: np.ndarray) -> None:
        self.N = self._normals(x.reshape(-1, 3))
        self.folded = self.edge_cos(self.N) < self.cos_fold

    def ok(self, x: np.ndarray) -> bool:
        N = self._normals(x.reshape(-1, 3))
        if np.any((N * self.N).sum(axis=1) < self.cos_turn):
            return False
        return not (self.check_folds and np.any((self.edge_cos(N) < self.cos_fold) & ~self.folded))
