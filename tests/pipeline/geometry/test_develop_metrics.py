"""What the develop stage measures (pipeline.geometry.developable.metrics): where the curvature sits."""

import numpy as np
import pytest

from pipeline.geometry.core.quantities import angle_defect
from pipeline.geometry.developable.metrics import seam_metrics
from tests.meshdata import perturbed_sphere




def _pyramid(k=9, h=0.5):
    """Square pyramid z = h (1 − max(|x|, |y|)) on a k×k grid with its diagonals as creases: the
    apex is the only vertex with K ≠ 0 (a cone); the crease vertices are straight hinges."""
    x, y = np.meshgrid(np.linspace(-1, 1, k), np.linspace(-1, 1, k))
    V = np.stack([x.ravel(), y.ravel(), (h * (1 - np.maximum(np.abs(x), np.abs(y)))).ravel()], axis=1)
    idx = np.arange(k * k).reshape(k, k)
    F = []
    for i in range(k - 1):
        for j in range(k - 1):
            a, b, c, d = idx[i, j], idx[i, j + 1], idx[i + 1, j + 1], idx[i + 1, j]
            # split each quad along the diagonal pointing at the apex, so the creases are mesh edges
            if (i < k // 2) == (j < k // 2):
                F += [(a, b, c), (a, c, d)]
            else:
                F += [(a, b, d), (b, c, d)]
    return V, np.asarray(F, dtype=np.int64)


def test_seam_metrics_cone_versus_curve():
    V, F = _pyramid()
    m = seam_metrics(V, F)
    assert m["curved_vertices"] == 1 and m["isolated_fraction"] == 1.0 and m["seam_curve_fraction"] == 0.0
    assert m["curved_components"] == 1 and m["isolated_K_fraction"] == 1.0
    # against the definition, on a noisy sphere: count curved neighbours by brute force
    Vs, Fs = perturbed_sphere(seed=5, subdivisions=2)
    K = np.abs(angle_defect(Vs, Fs))
    hot = K >= 0.05
    m = seam_metrics(Vs, Fs, threshold=0.05)
    nbrs = [set() for _ in range(len(Vs))]
    for a, b, c in Fs:
        for u, v in ((a, b), (b, c), (c, a)):
            nbrs[u].add(v)
            nbrs[v].add(u)
    count = np.array([sum(hot[j] for j in nbrs[i]) for i in range(len(Vs))])
    assert m["curved_vertices"] == hot.sum()
    assert m["seam_curve_fraction"] == pytest.approx(np.mean(count[hot] >= 2))
    assert m["isolated_fraction"] == pytest.approx(np.mean(count[hot] == 0))
    assert m["seam_curve_K_fraction"] == pytest.approx(K[hot & (count >= 2)].sum() / K[hot].sum())
