"""The angle defect K_v = 2π − Σ_f θ_v^f (7.1) as the develop flow differentiates it: the corner-angle
gradients (C.3), the defect at every vertex and its sparse Jacobian ∂K/∂x (the snap's constraint
function), and the mask of the vertices where K counts.

The defect's gradient is assembled from :func:`corner_angle_gradients`, corner by corner, both by the
defect penalty (:func:`pipeline.geometry.developable.penalties.defect_penalty`) and by
:func:`defect_jacobian`. (The energies' reverse pass in :mod:`.energies` regroups the same terms per
edge; its sums round differently, so the two are not interchangeable bit for bit.)
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from pipeline.geometry.core.quantities import angle_sums
from pipeline.geometry.core.topology import boundary_vertex_mask
from pipeline.geometry.developable.kernels import corner_angle_gradient_blocks, corner_sin_cos, defect_jacobian_values

__all__ = ["interior_vertex_mask", "corner_angles_jit", "angle_defect_all", "corner_angle_gradients", "DefectJacobian", "defect_jacobian"]


def interior_vertex_mask(F: np.ndarray, n: int) -> np.ndarray:
    """``(n,) bool``: vertices that are referenced by a face and not on the boundary, the vertices
    whose angle defect (7.1) is measured (boundary vertices have K = 0, thesis §6.3.2)."""
    return ~boundary_vertex_mask(F, n) & (np.bincount(F.ravel(), minlength=n) > 0)


def corner_angles_jit(X: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``θ (m,3)``: :func:`pipeline.geometry.core.quantities.corner_angles` bit for bit, its sines
    and cosines in one compiled pass (:func:`~.kernels.corner_sin_cos`, ~4× faster at 24k faces);
    for the develop flow's line searches, which evaluate it on every trial."""
    s, c = corner_sin_cos(np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64))
    return np.arctan2(s, c)


def angle_defect_all(X: np.ndarray, F: np.ndarray, angles: np.ndarray | None = None) -> np.ndarray:
    """``(n,)``: 2π − Σ_f θ_v^f (7.1) at *every* vertex, boundary vertices included (unlike
    :func:`pipeline.geometry.core.quantities.angle_defect`, which sets those to 0): the rows of
    :func:`defect_jacobian`. ``angles (m,3)``: the corner angles, when already computed."""
    return 2 * np.pi - angle_sums(X, F, len(X), angles)


def corner_angle_gradients(X: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the corner angles (C.3): ``(Gj, Gk)``, each ``(m,3,3)``.

    For corner ``i`` of face ``f`` (vertex ``F[f,i]``), with ``j = i+1``, ``k = i+2`` (mod 3) and N
    the unit normal of the counter-clockwise face: ``Gj[f,i] = ∇_{x_j} θ_i = −N × (x_j − x_i)/|x_j − x_i|²``,
    ``Gk[f,i] = ∇_{x_k} θ_i = N × (x_k − x_i)/|x_k − x_i|²`` and ``∇_{x_i} θ_i = −(Gj + Gk)``
    (the 1/length factor missing from (C.3) as printed, see :mod:`.energies`). One compiled pass
    over the faces (:func:`~.kernels.corner_angle_gradient_blocks`).
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    return corner_angle_gradient_blocks(X, np.ascontiguousarray(F, dtype=np.int64))


class DefectJacobian:
    """The angle defects and their sparse Jacobian ∂K/∂x (:func:`defect_jacobian`) for one
    connectivity ``F (m,3)`` on ``n`` vertices, the sparsity pattern built once: an evaluation
    then only computes the corner-angle gradients and sums the entries of each pattern slot
    (:func:`~.kernels.defect_jacobian_values`, in the order ``np.bincount`` did), instead of a
    COO → CSR conversion with its sort (~5× the cost at 24k faces)."""

    def __init__(self, F: np.ndarray, n: int):
        self.F, self.n = F, n
        # the entries of corner i (vertex F[:, i]) in the columns of its face's vertices F[:, i],
        # F[:, i+1], F[:, i+2], three coordinates each, in the order __call__ lists their values;
        # the pattern slots are sorted by (row, column): the vertex pairs (row v, column vertex u),
        # found once per pair (a third of the entries to sort), each spread over u's coordinates
        pairs = []
        for i in range(3):
            j, k = (i + 1) % 3, (i + 2) % 3
            for col in (F[:, i], F[:, j], F[:, k]):
                pairs.append(F[:, i].astype(np.int64) * n + col)
        uv, pair_slot = np.unique(np.stack(pairs), return_inverse=True)   # (9, m) pairs in that order
        self.slot = (3 * pair_slot.reshape(9, 1, -1) + np.arange(3)[:, None]).ravel()
        self.indices = (3 * (uv % n)[:, None] + np.arange(3)).ravel()
        self.indptr = 3 * np.searchsorted(uv // n, np.arange(n + 1))

    def __call__(self, X: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
        """``(K (n,), J (n, 3n))`` at the positions ``X (n,3)``."""
        F = self.F
        K = angle_defect_all(X, F, corner_angles_jit(X, F))
        Gj, Gk = corner_angle_gradients(X, F)
        # ∇K = −∇θ, at the corner's vertex and the next two, summed into the slots
        data = defect_jacobian_values(Gj, Gk, self.slot, len(self.indices))
        return K, sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, 3 * self.n))


def defect_jacobian(X: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
    """Angle defects ``K (n,)`` (:func:`angle_defect_all`) and their sparse Jacobian ``J (n, 3n)``:
    row v is ∇K_v = −Σ_f ∇θ_v^f (7.1), (C.3); column ``3u + d`` is coordinate d of vertex u.
    (Repeated evaluations on one connectivity: :class:`DefectJacobian`.)"""
    return DefectJacobian(F, len(X))(X)
