"""The seam set of the develop finish."""

from __future__ import annotations

import numpy as np


def finish_seam_mask(V: np.ndarray, F: np.ndarray, name: str, energy_threshold: float, defect_threshold: float = 0.0,
                  min_size: int = 1) -> np.ndarray:
    """Boolean mask of the seam vertices of a flowed mesh: per-vertex energy ``name`` ≥
    ``energy_threshold`` (the vertices the flow could not make hinges: where the Gauss image is
    wide, i.e. where the curvature sits, §7.2.4), or |K| ≥ ``defect_threshold`` (> 0; spikes have a
    large Gauss image of small width, which the covariance energy misses, §7.2.3). Connected groups
    (through mesh edges) of fewer than ``min_size`` seam vertices are dropped."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from pipeline.geometry.developable.energies import energy
    from pipeline.geometry.core.topology import unique_edges
    from pipeline.geometry.core.quantities import angle_defect

    n = len(V)
    S = energy(name, V, F)[0] >= energy_threshold
    if defect_threshold > 0:
        S |= np.abs(angle_defect(V, F)) >= defect_threshold
    if min_size > 1 and S.any():
        E, _ = unique_edges(F)
        E = E[S[E[:, 0]] & S[E[:, 1]]]
        labels = connected_components(sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)),
                                      directed=False)[1]
        size = np.bincount(labels[S], minlength=n)
        S &= size[labels] >= min_size
    return S
