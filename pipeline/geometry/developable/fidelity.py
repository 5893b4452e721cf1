"""Fidelity correspondences of the flow."""

from __future__ import annotations

import numpy as np


class Anchor:
    """Fidelity correspondences, refreshed every few steps: for every flowed vertex the closest
    point ``P`` of the stage input (pulls the result onto the input), and for every input vertex
    the nearest flowed vertex ``reverse`` (pulls the result out to input regions it has left, e.g.
    concavities the flow bridged — the other half of the symmetric Hausdorff distance)."""

    def __init__(self, distance, tolerance: float, V0: np.ndarray, F0: np.ndarray):
        from pipeline.geometry.core.quantities import vertex_areas

        self.distance, self.tolerance, self.P = distance, tolerance, None
        self.V0 = V0
        A0 = vertex_areas(V0, F0, kind="barycentric")
        self.w0 = A0 / A0.sum()
        self.reverse = None

    def refresh(self, X: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.P = self.distance.query(X)[0]
        self.reverse = cKDTree(X).query(self.V0)[1]
