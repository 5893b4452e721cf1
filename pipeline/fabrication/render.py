"""Matplotlib drawings of sheets (PNG previews, a real-size PDF with an assembly page)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.fabrication.drawing import LAYERS, SheetDrawing


def draw_sheet(ax, drawing: SheetDrawing, lw: float = 0.4) -> None:
    from matplotlib.collections import LineCollection

    dashes = {"SCORE_MOUNTAIN": (0, (4, 1.5, 0.5, 1.5)), "SCORE_VALLEY": (0, (3, 1.5))}
    for name, polylines, closed in drawing.layers():
        segs = [np.vstack([p, p[:1]]) if closed else p for p in polylines]
        if segs:
            ax.add_collection(LineCollection(segs, colors=LAYERS[name][1], linewidths=lw,
                                             linestyles=dashes.get(name, "solid")))
    ax.set_xlim(0, drawing.width)
    ax.set_ylim(0, drawing.height)
    ax.set_aspect("equal")
    ax.set_axis_off()


def sheet_png(drawing: SheetDrawing, path: Path, title: str = "", dpi: int = 100) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(drawing.width / 25.4, drawing.height / 25.4 + 0.3))
    ax = fig.add_axes([0, 0, 1, drawing.height / (drawing.height + 7.62)])
    draw_sheet(ax, drawing)
    if title:
        fig.suptitle(title, fontsize=8, y=0.995)
    fig.savefig(path, dpi=dpi, metadata={"Software": None})
    plt.close(fig)


def model_picture(ax, V, F, piece, title=""):
    """Pieces numbered on a small picture of the model (orthographic, painter's algorithm)."""
    from matplotlib.collections import PolyCollection

    V = np.asarray(V, dtype=np.float64)
    c = V.mean(axis=0)
    a, b = np.radians(30), np.radians(20)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    # view along -y after rotation: screen x = X, screen y = Z, depth = Y
    P = (V - c) @ (Rx @ Rz).T
    tri = P[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    depth = tri[:, :, 1].mean(axis=1)
    order = np.argsort(-depth)
    cmap = __import__("matplotlib").colormaps["tab20"]
    shade = 0.55 + 0.45 * np.abs(n[:, 1]) / np.maximum(np.linalg.norm(n, axis=1), 1e-300)
    colors = cmap(np.asarray(piece) % 20)[:, :3] * shade[:, None]
    ax.add_collection(PolyCollection(tri[order][:, :, [0, 2]], facecolors=colors[order], edgecolors="none"))
    for p in np.unique(piece):
        sel = np.asarray(piece) == p
        cen = tri[sel].mean(axis=(0, 1))
        front = depth[sel].min() <= np.median(depth)
        ax.text(cen[0], cen[2], f"P{p + 1}", fontsize=6, ha="center", va="center",
                color="black" if front else "0.5")
    ax.set_xlim(P[:, 0].min(), P[:, 0].max())
    ax.set_ylim(P[:, 2].min(), P[:, 2].max())
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)


def write_pdf(drawings: list[SheetDrawing], path: Path, V, F, piece, titles: list[str]) -> None:
    """All sheets at real size, then an assembly page; deterministic (no creation date)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_pdf import PdfPages

    with PdfPages(path, metadata={"CreationDate": None, "Producer": None, "Creator": "devfab"}) as pdf:
        for d, title in zip(drawings, titles):
            fig = plt.figure(figsize=(d.width / 25.4, d.height / 25.4))
            ax = fig.add_axes([0, 0, 1, 1])
            draw_sheet(ax, d, lw=0.3)
            ax.text(2, d.height - 2, title, fontsize=6, va="top", color="0.4")
            pdf.savefig(fig)
            plt.close(fig)
        w, h = (drawings[0].width, drawings[0].height) if drawings else (210.0, 297.0)
        fig = plt.figure(figsize=(w / 25.4, h / 25.4))
        model_picture(fig.add_axes([0.05, 0.05, 0.9, 0.85]), V, F, piece,
                      title="assembly: glue edges with equal numbers; tabs fold behind (mountain)")
        pdf.savefig(fig)
        plt.close(fig)
