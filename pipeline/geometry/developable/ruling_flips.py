"""Edge flips that turn a developed mesh's triangulation towards its rulings, before the hinge finish.

A non-flat hinge has an antiparallel edge pair along its ruling (thesis Lemma 7.1), and a curved
triangle whose three vertices lie on three different rulings has a normal off its stars' great
circles; so a star becomes a hinge only where the triangulation follows the rulings. The paper's
flow moves vertices and never realigns edges. Each quad (a, b, c, d) of two faces on the
interior edge ab is flipped to cd when cd runs closer to the ruling direction r than ab does
(|ê_cd·r| − |ê_ab·r| > ``RULING_FLIP_MARGIN``, r the mean of the star poles u_v of
:func:`~pipeline.geometry.developable.hinge.star_planes` at the quad's corners). A flip is made only
if it keeps every corner at or above the angle floor, changes the surface by at most
``max_error`` (the old diagonal's midpoint to the new faces), turns no face normal by more than
``RULING_FLIP_MAX_TURN_DEG`` against the quad's mean normal, and touches no seam vertex. Batches
are independent sets of quads (:func:`~pipeline.geometry.remeshing.edits.flip_edges`). Vertices
do not move, so every per-vertex field (seam mask, fidelity closest points, orientation references)
stays valid.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.developable.hinge import star_planes
from pipeline.geometry.remeshing.edits import flip_edges

__all__ = ["RULING_FLIP_MARGIN", "RULING_FLIP_MAX_TURN_DEG", "RULING_FLIP_MAX_ERROR", "ruling_aligned_flips"]

#: a flip must gain at least this much in |cos| between the diagonal and the ruling
RULING_FLIP_MARGIN = 0.4
#: a new face's normal stays within this many degrees of the quad's mean normal
RULING_FLIP_MAX_TURN_DEG = 25.0
#: the largest surface change of one flip, as a fraction of the bounding-box diagonal (the flow runs
#: on a unit-diagonal copy)
RULING_FLIP_MAX_ERROR = 1e-3


def _off_seam_quads(seam: np.ndarray):
    """An ``edge_filter`` for :func:`flip_edges` (which only offers interior edges): edges whose two
    faces have no seam vertex."""
    def keep(V, F, T):
        touched = seam[F].any(axis=1)
        return ~touched[T.ef[:, 0]] & ~touched[T.ef[:, 1]]
    return keep


def ruling_aligned_flips(X: np.ndarray, F: np.ndarray, seam: np.ndarray, min_angle_deg: float,
                         max_error: float = RULING_FLIP_MAX_ERROR, rounds: int = 10) -> tuple[np.ndarray, int]:
    """Flip the interior edges of ``(X (n,3), F (m,3))`` off the seams ``seam (n,) bool`` whose quads'
    other diagonal follows the ruling field better (module docstring); ``max_error``: the largest
    surface change per flip (units of X); at most ``rounds`` batches. Returns ``(F', flips)``."""
    return flip_edges(X, F, mode="ruling", ruling=lambda V, G: star_planes(V, G)[1],
                      margin=RULING_FLIP_MARGIN, normal_cos=math.cos(math.radians(RULING_FLIP_MAX_TURN_DEG)),
                      rounds=rounds, min_angle_keep=math.radians(min_angle_deg), max_dihedral_cos=-1.0,
                      max_error=max_error, edge_filter=_off_seam_quads(seam))
