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


def test_isolated_cones_stay_seams_when_they_hold_a_seams_worth_of_curvature():
    """A 4-1 subdivided icosahedron (one subdivision, then midpoints): 42 isolated cones of
    0.27–0.31 rad, every other vertex flat. With min_size 5 and the defect threshold 0.03 each cone
    holds more than 5 × 0.03 rad, so all 42 stay seams (flattening them would crumple the stars
    around them); at the threshold 0.1 (5 × 0.1 = 0.5 rad) each is a group too small and too flat,
    and none stays. The energy threshold is out of reach here, so only the defect marks them."""
    import trimesh

    from pipeline.geometry.core.subdivision import midpoint_subdivide

    ico = trimesh.creation.icosphere(subdivisions=1)
    V, F, _ = midpoint_subdivide(np.asarray(ico.vertices), np.asarray(ico.faces), {})
    K = np.abs(angle_defect(V, F))
    cones = K > 1e-9
    assert cones.sum() == 42 and 0.15 < K[cones].min() and K[cones].max() < 0.5
    S = finish_seam_mask(V, F, "cov", np.inf, defect_threshold=0.03, min_size=5)
    assert np.array_equal(S, cones)
    assert not finish_seam_mask(V, F, "cov", np.inf, defect_threshold=0.1, min_size=5).any()
    assert np.array_equal(finish_seam_mask(V, F, "cov", np.inf, defect_threshold=0.1, min_size=1), cones)


def test_thin_seam_mask_leaves_a_connected_curve_one_vertex_wide():
    # a band three vertices wide along the middle row of a grid: thinning keeps one connected curve
    # from end to end (the row of highest priority), drops the rest, and a curve already thin stays
    import numpy as np

    from pipeline.geometry.core.topology import graph_components
    from pipeline.geometry.developable.seams import induced_edges, thin_seam_mask

    nx, ny = 12, 9
    idx = lambda i, j: i * ny + j
    F = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            F += [(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i, j + 1))]
    F = np.asarray(F)
    I, J = np.divmod(np.arange(nx * ny), ny)
    band = (np.abs(J - 4) <= 1) & (I >= 2) & (I <= 9)
    priority = -np.abs(J - 4).astype(float)          # the middle row is strongest
    thin = thin_seam_mask(F, band, priority)
    assert (thin <= band).all() and thin.sum() < band.sum()
    count, labels = graph_components(len(I), induced_edges(F, thin))
    assert len(np.unique(labels[thin])) == 1                  # still one connected set
    assert thin[(J == 4) & (I >= 2) & (I <= 9)].all()         # the strongest row is kept whole
    # one vertex wide: no seam vertex has all the vertices of one face's other corners in the set
    # beside it across the band (no triangle of seam vertices is left)
    assert not thin[F].all(axis=1).any()
    again = thin_seam_mask(F, thin, priority)
    assert np.array_equal(again, thin)
