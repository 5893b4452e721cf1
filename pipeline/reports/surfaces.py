"""Pictures of the milling stage's ruled surfaces: coloured by twist with the unmillable spans marked,
and the collision-free share per patch (matplotlib, Agg, byte-deterministic).

Both read only the milling artifact: its surfaces (``surface_*`` arrays, in mm), its tool positions
(``cl_patch``, ``cl_u``, ``cl_twist_deg``, ``cl_dropped``) and ``patch_millable_share``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TWIST_RANGE_DEG = 2.0          # the colour scale's top: the twist a flank cutter tolerates (target max)
COLLIDES_RGB = (0.86, 0.08, 0.08)


def span_quads(artifact, sub: int = 3, rows: int = 2):
    """The surfaces cut into quads: per span between consecutive tool positions of a surface, ``sub``
    steps along the rails and ``rows`` across. Returns ``(quads (q,4,3) in mesh units, twist_deg (q,),
    unmillable (q,))`` — a span's twist is the larger of its two positions', it is unmillable when either
    end is dropped (``cl_dropped``)."""
    from pipeline.fabrication.ruled_surface import surfaces_from_arrays

    a = artifact.arrays
    s = artifact.metrics.get("mm_per_unit", 1.0) or 1.0
    patch, u, tw, bad = (np.asarray(a[k]) for k in ("cl_patch", "cl_u", "cl_twist_deg", "cl_dropped"))
    quads, twist, coll = [], [], []
    v = np.linspace(0.0, 1.0, rows + 1)
    for surf, p in zip(surfaces_from_arrays(a), np.asarray(a["surface_patch"]).tolist()):
        sel = np.flatnonzero(patch == p)
        if len(sel) < 2:
            continue
        uu = u[sel]
        t = np.linspace(0.0, 1.0, sub + 1)
        U = (uu[:-1, None] + np.diff(uu)[:, None] * t[None, :]).reshape(-1)         # (spans*(sub+1),)
        P = surf.evaluate(U[:, None], v[None, :]).reshape(len(uu) - 1, sub + 1, rows + 1, 3) / s
        q = np.stack([P[:, :-1, :-1], P[:, 1:, :-1], P[:, 1:, 1:], P[:, :-1, 1:]], axis=3)  # (spans,sub,rows,4,3)
        quads.append(q.reshape(-1, 4, 3))
        per_span = sub * rows
        twist.append(np.repeat(np.maximum(tw[sel][:-1], tw[sel][1:]), per_span))
        coll.append(np.repeat(bad[sel][:-1] | bad[sel][1:], per_span))
    if not quads:
        return np.zeros((0, 4, 3)), np.zeros(0), np.zeros(0, bool)
    return np.concatenate(quads), np.concatenate(twist), np.concatenate(coll)


def lambert(normals: np.ndarray, light=(0.3, -0.5, 0.8)) -> np.ndarray:
    """Shade factor per unit normal (two-sided Lambert with an ambient floor), as in the mesh previews."""
    light = np.asarray(light, float) / np.linalg.norm(light)
    return 0.35 + 0.65 * np.abs(normals @ light)


def render_milling_surfaces(artifact, path: Path, elev: float = 20.0, azim: float = 145.0) -> None:
    """Write a PNG of the milling surfaces over the mesh: the surfaces coloured by twist (0 to
    :data:`TWIST_RANGE_DEG`, above saturated), spans that cannot be cut without the cutter entering the model (even lifted) in red,
    the mesh outside the milled patches in grey."""
    import matplotlib
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from pipeline.reports.preview import frame_3d_axes, preview_figure, save_png, shaded_face_colors

    V, F, m = artifact.V, artifact.F, artifact.metrics
    quads, twist, coll = span_quads(artifact)
    milled = np.isin(np.asarray(artifact.face_fields["patch"]), np.asarray(artifact.arrays["surface_patch"]))
    grey = shaded_face_colors(V, F)[~milled]
    n = np.cross(quads[:, 2] - quads[:, 0], quads[:, 3] - quads[:, 1])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    cmap = matplotlib.colormaps["viridis"]
    rgba = cmap(np.clip(twist / TWIST_RANGE_DEG, 0.0, 1.0))
    rgba[coll, :3] = COLLIDES_RGB
    rgba[:, :3] *= lambert(n)[:, None]
    polys = list(V[F[~milled]]) + list(quads)
    colors = np.vstack([grey, rgba]) if len(polys) else np.zeros((0, 4))
    plt, fig = preview_figure()
    ax = fig.add_subplot(111, projection="3d")
    ax.set_proj_type("ortho")
    ax.add_collection3d(Poly3DCollection(polys, facecolors=colors, edgecolors=(0, 0, 0, 0.03), linewidths=0.1))
    frame_3d_axes(ax, V, elev=elev, azim=azim)
    sm = matplotlib.cm.ScalarMappable(cmap=cmap, norm=matplotlib.colors.Normalize(0.0, TWIST_RANGE_DEG))
    fig.colorbar(sm, ax=ax, shrink=0.6, extend="max", label="twist along the ruling (°); red: not millable")
    ax.set_title(f"milling: {int(m.get('surfaces', 0))} surfaces in {int(m.get('step_shells', 0))} shells, "
                 f"STEP faces {100 * m.get('step_area_share', 0):.0f} % of the area\n"
                 f"twist mean {m.get('step_twist_mean_deg', 0):.2f}°, max {m.get('step_twist_max_deg', 0):.2g}°; "
                 f"millable {100 * m.get('millable_share', 0):.0f} % of the surfaces "
                 f"({100 * m.get('millable_share_unlifted', 0):.0f} % without lifting)", fontsize=9)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def plot_millable_share(artifact, path: Path) -> None:
    """Write a PNG of two bar charts per surface (in patch order): the share of its area the cutter
    mills without colliding (bar colour: the shell it is sewn into; the overall share in the title),
    and below the deepest entry of the model into the cutter over its positions, split by where: the
    patch itself, its surroundings, a remote part (log scale, the tolerance dashed)."""
    import matplotlib

    from pipeline.reports.html import new_figure, save_figure

    a, m = artifact.arrays, artifact.metrics
    share = np.asarray(a["patch_millable_share"], float)
    group = np.asarray(a["surface_group"], np.int64)
    fig = new_figure((8.0, 5.6))
    ax, bx = fig.subplots(2, 1, sharex=True)
    x = np.arange(len(share))
    ax.bar(x, 100 * share, width=0.85, color=matplotlib.colormaps["tab20"]((group % 20) / 19.0))
    ax.set_xlim(-1, max(len(share), 1))
    ax.set_ylim(0, 100)
    ax.set_ylabel("millable area (%)")
    ax.set_title(f"millable share per patch (lifted up to the limit): overall {100 * m.get('millable_share', 0):.1f} "
                 f"% of the surfaces "
                 f"({int(m.get('collision_positions', 0))} of {int(m.get('tool_positions', 0))} positions collide, "
                 f"{int(m.get('lifted_positions', 0))} lifted clear)",
                 fontsize=9)
    patch = np.asarray(a["cl_patch"])
    depth = np.zeros((len(share), 3))
    for k, name in enumerate(("cl_own_penetration_mm", "cl_near_penetration_mm", "cl_remote_penetration_mm")):
        per = np.zeros(int(patch.max(initial=-1)) + 1)
        np.maximum.at(per, patch, np.asarray(a[name]))
        depth[:, k] = per[np.asarray(a["surface_patch"])] if len(per) else 0.0
    floor = 1e-4
    for k, (label, c) in enumerate((("own patch", "tab:red"), ("its surroundings", "tab:orange"),
                                    ("remote part", "tab:purple"))):
        bx.bar(x + (k - 1) * 0.28, np.maximum(depth[:, k], floor), width=0.28, color=c, label=label, bottom=0)
    bx.set_yscale("log")
    bx.set_ylim(floor, max(float(depth.max(initial=0.0)) * 2, 1.0))
    tol = m.get("collision_tolerance_mm", 0.01)
    bx.axhline(tol, color="0.3", ls="--", lw=0.8)
    bx.set_ylabel("deepest entry of the model (mm)")
    bx.set_xlabel("surface (strips patch order); top colour: sewn shell")
    bx.legend(loc="upper right", fontsize=7, ncol=3)
    for axx in (ax, bx):
        axx.grid(True, axis="y", color="0.9")
    fig.tight_layout()
    save_figure(fig, path)
