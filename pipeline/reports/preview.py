"""Stage previews: small, deterministic PNG pictures of meshes and fields (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

PREVIEW_DPI = 100


def preview_figure(size=(6.0, 4.5)):
    """``(pyplot, figure)``: a new matplotlib figure of ``size`` inches at the preview resolution (Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=size, dpi=PREVIEW_DPI)


def save_png(fig, path: Path) -> None:
    """Save with no timestamp/software metadata, so equal pictures give equal bytes."""
    fig.savefig(path, dpi=PREVIEW_DPI, metadata={"Software": None})


def shaded_face_colors(V: np.ndarray, F: np.ndarray, values: np.ndarray | None = None,
                       cmap: str = "viridis", light=(0.3, -0.5, 0.8)) -> np.ndarray:
    """RGBA per face: a Lambert-shaded grey, or a colour map of per-face ``values``, both darkened by
    the light direction so the shape reads in a still picture."""
    import matplotlib

    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.asarray(light, float) / np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.abs(n @ light)
    if values is None:
        base = np.tile([0.78, 0.80, 0.86, 1.0], (len(F), 1))
    else:
        v = np.asarray(values, float)
        lo, hi = np.nanmin(v), np.nanmax(v)
        t = (v - lo) / (hi - lo) if hi > lo else np.zeros_like(v)
        base = matplotlib.colormaps[cmap](t)
    rgba = base.copy()
    rgba[:, :3] *= shade[:, None]
    return rgba


def view_direction(elev: float = 20, azim: float = 145, vertical_axis: str = "y") -> np.ndarray:
    """``(3,)`` unit vector from the model towards the viewer of a 3-D axes set by
    ``view_init(elev, azim, vertical_axis)`` (degrees; equal aspect): a face whose normal has a positive
    dot product with it faces the viewer (its projection on the screen runs counter-clockwise)."""
    el, az = np.radians(elev), np.radians(azim)
    eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])   # z up
    return np.roll(eye, "xyz".index(vertical_axis) - 2)


def frame_3d_axes(ax, V: np.ndarray, elev: float = 20, azim: float = 145, vertical_axis: str = "y") -> None:
    """Fit a 3-D axes to the points ``V`` (equal aspect, zoomed in), set the standard preview view, hide
    the axes: the one framing every mesh preview shares."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 or 1.0
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1), zoom=1.45)
    ax.view_init(elev=elev, azim=azim, vertical_axis=vertical_axis)
    ax.set_axis_off()


def render_mesh(V: np.ndarray, F: np.ndarray, path: Path, title: str = "", face_values: np.ndarray | None = None,
                cmap: str = "viridis", colorbar_label: str | None = None, elev: float = 20, azim: float = 145,
                vertical_axis: str = "y") -> None:
    """Write a PNG of the mesh (orthographic 3-D view, painter-sorted faces) to ``path``.

    ``vertical_axis`` is the model's up axis (``"y"`` for most OBJ/PLY scans, ``"z"`` for terrain/CAD).
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    plt, fig = preview_figure()
    ax = fig.add_subplot(111, projection="3d")
    ax.set_proj_type("ortho")
    tris = V[F]
    coll = Poly3DCollection(tris, facecolors=shaded_face_colors(V, F, face_values, cmap), edgecolors=(0, 0, 0, 0.15),
                            linewidths=0.2)
    ax.add_collection3d(coll)
    frame_3d_axes(ax, V, elev=elev, azim=azim, vertical_axis=vertical_axis)
    if face_values is not None:
        import matplotlib

        v = np.asarray(face_values, float)
        sm = matplotlib.cm.ScalarMappable(cmap=cmap, norm=matplotlib.colors.Normalize(np.nanmin(v), np.nanmax(v)))
        fig.colorbar(sm, ax=ax, shrink=0.7, label=colorbar_label or "")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
