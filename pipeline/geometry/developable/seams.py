"""The seam set of the develop finish: the vertices the seam-aware polish and the snap leave curved,
so that the curvature (Gauss–Bonnet) ends on seam curves rather than on isolated cones.

Not the cut stage's ``seam_vertices`` (the thesis' seam vertices: interior vertices of the developed
mesh whose energy exceeds ε, optionally smoothed, the terminals of the cut graph): this set is fixed
once on the flowed mesh before the finish, adds the spikes the covariance energy misses (|K| above
a threshold), and drops small groups.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.quantities import angle_defect
from pipeline.geometry.core.topology import graph_components, unique_edges
from pipeline.geometry.developable.energies import energy

__all__ = ["induced_edges", "finish_seam_mask"]


def induced_edges(F: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``(k,2)``: the unique edges of ``F`` whose two end points are both in ``mask (n,) bool``."""
    E, _ = unique_edges(F)
    return E[mask[E[:, 0]] & mask[E[:, 1]]]


def finish_seam_mask(V: np.ndarray, F: np.ndarray, name: str, energy_threshold: float,
                     defect_threshold: float = 0.0, min_size: int = 1) -> np.ndarray:
    """``(n,) bool``: the seam vertices of the flowed mesh ``(V, F)`` that the develop finish exempts
    from the defect penalty and from the snap.

    A vertex is a seam vertex when its per-vertex energy ``name`` is ≥ ``energy_threshold`` (the
    vertices the flow could not make hinges: where the Gauss image is wide, i.e. where the
    curvature sits, §7.2.4), or when |K| ≥ ``defect_threshold`` (if > 0; spikes have a large Gauss
    image of small width, which the covariance energy misses, §7.2.3). Edge-connected groups of
    fewer than ``min_size`` seam vertices are dropped (they would end as isolated cones).

    The cut stage's ``seam_vertices`` is a different set (see the module docstring).
    """
    n = len(V)
    S = energy(name, V, F)[0] >= energy_threshold
    if defect_threshold > 0:
        S |= np.abs(angle_defect(V, F)) >= defect_threshold
    if min_size > 1 and S.any():
        labels = graph_components(n, induced_edges(F, S))[1]
        size = np.bincount(labels[S], minlength=n)
        S &= size[labels] >= min_size
    return S
