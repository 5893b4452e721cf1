"""Flow penalties and the angle-defect derivatives (pipeline.geometry.developable.penalties, .defect):
gradients against finite differences."""

import numpy as np

from pipeline.geometry.developable.defect import defect_jacobian
from pipeline.geometry.developable.penalties import defect_penalty, orientation_penalty
from tests.gradcheck import central_differences as finite_difference
from tests.meshdata import perturbed_sphere


def test_penalty_gradients_match_finite_differences():
    V, F = perturbed_sphere(seed=3, subdivisions=1)
    rng = np.random.default_rng(3)
    R = rng.standard_normal((len(F), 3))
    R /= np.linalg.norm(R, axis=1, keepdims=True)
    E, G = orientation_penalty(V, F, R, 0.3, 2.0)
    assert E > 0
    Gn = finite_difference(lambda X: orientation_penalty(X, F, R, 0.3, 2.0)[0], V)
    assert np.abs(G - Gn).max() <= 1e-6 * np.abs(Gn).max()
    interior = np.ones(len(V), dtype=bool)
    E, G = defect_penalty(V, F, interior, 0.3, 5.0)
    Gn = finite_difference(lambda X: defect_penalty(X, F, interior, 0.3, 5.0)[0], V)
    assert np.abs(G - Gn).max() <= 1e-6 * np.abs(Gn).max()
    # the smoothed-|K| (L1-like) variant, on a subset of the vertices (the seams exempt)
    mask = rng.random(len(V)) < 0.7
    E, G = defect_penalty(V, F, mask, 0.3, 5.0, 1e-2)
    Gn = finite_difference(lambda X: defect_penalty(X, F, mask, 0.3, 5.0, 1e-2)[0], V)
    assert E > 0 and np.abs(G - Gn).max() <= 1e-6 * np.abs(Gn).max()
    assert not G[~mask & ~np.isin(np.arange(len(V)), F[mask[F].any(axis=1)])].any()  # exempt stars feel nothing
    K, J = defect_jacobian(V, F)
    d = 1e-7 * rng.standard_normal(V.shape)
    K2, _ = defect_jacobian(V + d, F)
    assert np.abs(K2 - K - J @ d.ravel()).max() < 1e-10
