"""Preview helpers: the viewer direction agrees with matplotlib's own projection."""

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from pipeline.reports.preview import frame_3d_axes, view_direction  # noqa: E402


@pytest.mark.parametrize("vertical_axis", ["x", "y", "z"])
@pytest.mark.parametrize("elev, azim", [(20, 145), (-35, 10), (60, -120)])
def test_view_direction_front_faces_project_counter_clockwise(vertical_axis, elev, azim):
    """A face of an outward-oriented closed mesh faces the viewer exactly when matplotlib projects it
    counter-clockwise on the screen (an independent back-face test through ``ax.get_proj()``)."""
    import matplotlib.pyplot as plt
    import trimesh
    from mpl_toolkits.mplot3d import proj3d

    m = trimesh.creation.icosphere(subdivisions=3)
    m.apply_scale([1.0, 2.0, 0.5])
    m.apply_translation([3.0, 1.0, -2.0])
    V, F = m.vertices, m.faces
    fig = plt.figure()
    ax = fig.add_subplot(111, projection="3d")
    ax.set_proj_type("ortho")
    frame_3d_axes(ax, V, elev=elev, azim=azim, vertical_axis=vertical_axis)
    fig.canvas.draw()
    x, y, _ = proj3d.proj_transform(V[:, 0], V[:, 1], V[:, 2], ax.get_proj())
    plt.close(fig)
    P = np.c_[x, y]
    a, b = P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]
    ccw = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    d = N @ view_direction(elev, azim, vertical_axis)
    sure = np.abs(d) > 1e-6 * np.abs(d).max()          # faces seen edge-on can go either way
    assert np.array_equal(ccw[sure] > 0, d[sure] > 0)
    assert 0.3 < np.mean(d > 0) < 0.7
    assert np.isclose(np.linalg.norm(view_direction(elev, azim, vertical_axis)), 1.0)
