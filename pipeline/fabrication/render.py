"""Matplotlib drawings of sheets (PNG previews, a real-size PDF with an assembly page)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.fabrication.drawing import FILLED_LAYERS, LAYERS, SheetDrawing


def draw_sheet(ax, drawing: SheetDrawing, lw: float = 0.4) -> None:
    """Every layer of ``drawing`` on ``ax`` in mm: the SVG dash pattern of :data:`LAYERS` as the line
    style, the filled layers (registration marks) filled."""
    from matplotlib.collections import LineCollection, PolyCollection

    for name, polylines, closed in drawing.layers():
        if not polylines:
            continue
        rgb, dash = LAYERS[name][1], LAYERS[name][3]
        if name in FILLED_LAYERS:
            ax.add_collection(PolyCollection(polylines, facecolors=rgb, edgecolors="none"))
            continue
        segs = [np.vstack([p, p[:1]]) if closed else p for p in polylines]
        style = (0, tuple(float(v) for v in dash.split())) if dash else "solid"
        ax.add_collection(LineCollection(segs, colors=rgb, linewidths=lw, linestyles=style))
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


def model_picture(ax, V, F, piece, title="", rasterized: bool = False):
    """Pieces numbered on a small picture of the model: seen along its thinnest bounding-box axis (the
    side of a cow), y up unless that is the view axis (then z), turned 20° and tilted 15° for depth;
    orthographic, painter's algorithm; labels of pieces facing away drawn grey. ``rasterized``: the
    shaded faces become one image in vector output (PDF), the labels stay text."""
    from matplotlib.collections import PolyCollection

    V = np.asarray(V, dtype=np.float64)
    piece = np.asarray(piece)
    view = int(np.argmin(np.ptp(V, axis=0)))
    up = 1 if view != 1 else 2
    right = 3 - view - up
    B = np.eye(3)[[right, up, view]]               # rows: screen x, screen y, towards the viewer
    if np.linalg.det(B) < 0:
        B[0] *= -1
    a, b = np.radians(20), np.radians(15)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    P = (V - V.mean(axis=0)) @ (Rx @ Ry @ B).T     # screen x, screen y, depth (towards the viewer)
    tri = P[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    depth = tri[:, :, 2].mean(axis=1)
    order = np.argsort(depth)
    cmap = __import__("matplotlib").colormaps["tab20"]
    colors = cmap(piece % 20)[:, :3] * (0.55 + 0.45 * np.abs(n[:, 2]))[:, None]
    ax.add_collection(PolyCollection(tri[order][:, :, :2], facecolors=colors[order], edgecolors=colors[order],
                                     linewidths=0.2, rasterized=rasterized))
    for p in np.unique(piece):
        sel = piece == p
        cen = tri[sel].mean(axis=(0, 1))
        facing = np.sum(n[sel, 2]) > 0
        ax.text(cen[0], cen[1], f"P{p + 1}", fontsize=6, ha="center", va="center",
                color="black" if facing else "0.55")
    ax.set_xlim(P[:, 0].min(), P[:, 0].max())
    ax.set_ylim(P[:, 1].min(), P[:, 1].max())
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)


def assembly_png(path: Path, V, F, piece, dpi: int = 110) -> None:
    """The assembly picture alone (pieces numbered on the model), for the run index."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7, 7))
    model_picture(fig.add_axes([0.02, 0.02, 0.96, 0.9]), V, F, piece, title="pieces on the model")
    fig.savefig(path, dpi=dpi, metadata={"Software": None})
    plt.close(fig)


def write_pdf(drawings: list[SheetDrawing], path: Path, V, F, piece, titles: list[str]) -> None:
    """All sheets at real size, then an assembly page; deterministic (no creation date). The sheets are
    vector drawings; the assembly page's shaded faces are one 200 dpi image under vector labels (as
    thousands of PDF paths they took ~0.7 s to write and slowed every viewer)."""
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
                      title="assembly: glue edges with equal numbers; tabs fold behind (mountain)", rasterized=True)
        pdf.savefig(fig, dpi=200)
        plt.close(fig)
