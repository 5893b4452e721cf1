"""Central finite differences for the gradient checks of the tests."""

import numpy as np


def central_differences(fun, X: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """``(n,3)``: (fun(X + h e) − fun(X − h e)) / 2h for every coordinate e of ``X (n,3)`` (a loop over
    the coordinates: test meshes are small)."""
    G = np.zeros_like(X)
    for i in range(len(X)):
        for j in range(3):
            Xp, Xm = X.copy(), X.copy()
            Xp[i, j] += h
            Xm[i, j] -= h
            G[i, j] = (fun(Xp) - fun(Xm)) / (2 * h)
    return G
