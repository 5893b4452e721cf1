"""The seam set of the develop finish (pipeline.geometry.developable.seams)."""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from pipeline.geometry.core.quantities import angle_defect
from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.developable.energies import energy
from pipeline.geometry.developable.seams import finish_seam_mask
from tests.meshdata import perturbed_sphere




def test_finish_seam_mask_threshold_and_min_size():
    V, F = perturbed_sphere(seed=6)
    lam = energy("cov", V, F)[0]
    t = float(np.percentile(lam, 80))
    S1 = finish_seam_mask(V, F, "cov", t)
    assert np.array_equal(S1, lam >= t)
    S2 = finish_seam_mask(V, F, "cov", t, defect_threshold=0.2)
    assert np.array_equal(S2, S1 | (np.abs(angle_defect(V, F)) >= 0.2))
    S3 = finish_seam_mask(V, F, "cov", t, min_size=4)
    assert (S3 <= S1).all() and S3.sum() < S1.sum()
    # every kept vertex lies in a group of >= 4 seam vertices (edge-connected), counted independently
    E, _ = unique_edges(F)
    E = E[S3[E[:, 0]] & S3[E[:, 1]]]
    lab = connected_components(sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(len(V),) * 2))[1]
    assert np.bincount(lab[S3]).max() >= 4 and np.bincount(lab[S3])[np.unique(lab[S3])].min() >= 4
