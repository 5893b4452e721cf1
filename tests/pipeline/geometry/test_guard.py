"""The fold guard: a trial step that folds an interior edge past 150° is rejected when the fold test is
on (the snap), accepted when only the face-turn test runs (the flow); the face-turn test itself."""

import numpy as np

from pipeline.geometry.developable.guard import FOLD_DEG, FoldGuard


def hinge(angle_deg: float) -> np.ndarray:
    """Two triangles on the edge (0,0,0)-(1,0,0); the second is turned by ``angle_deg`` about it (its
    normal turns by that angle from the first's)."""
    a = np.radians(angle_deg)
    return np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -np.cos(a), -np.sin(a)]], float)


F = np.array([[0, 1, 2], [1, 0, 3]])


def test_a_step_that_folds_an_edge_past_150_degrees_is_rejected_only_with_the_fold_test():
    start = hinge(100.0).ravel()
    for turn, folds in ((140.0, False), (FOLD_DEG - 1, False), (FOLD_DEG + 1, True), (170.0, True)):
        trial = hinge(turn).ravel()
        with_folds = FoldGuard(F, 180.0, check_folds=True)
        with_folds.set(start)
        only_turns = FoldGuard(F, 180.0)
        only_turns.set(start)
        assert with_folds.ok(trial) is (not folds), turn
        assert only_turns.ok(trial)


def test_an_edge_folded_already_does_not_block_the_step_and_face_turns_are_limited():
    folded = hinge(160.0).ravel()
    guard = FoldGuard(F, 180.0, check_folds=True)
    guard.set(folded)
    assert guard.ok(hinge(165.0).ravel())          # it was folded at the start of the step
    small = FoldGuard(F, 45.0)
    small.set(hinge(100.0).ravel())
    assert small.ok(hinge(130.0).ravel()) and not small.ok(hinge(150.0).ravel())   # the moved face turns 30° / 50°
