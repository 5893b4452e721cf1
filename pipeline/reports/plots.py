"""Plots a stage's ``figures()`` draws for the run report: a per-step optimisation history and a flat
layout of pieces coloured by a per-face value. Drawn with matplotlib (Agg) on a fresh figure, written
atomically, byte-deterministic (equal inputs give equal PNG bytes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.reports.html import new_figure, save_figure

ROUND_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def plot_history(history: np.ndarray, path: Path, title: str = "energy history") -> None:
    """Write a PNG of an optimisation history: energy (top) and gradient norm (bottom) per step, one
    colour per round, dashed lines where a round starts; log scale (symlog if a value is <= 0).

    Inputs: ``history`` (h,5) rows ``(round, iteration, energy, |gradient| / sqrt(n), faces)``, one per
    step over all rounds; ``path`` the PNG to write; ``title`` above the energy axes.
    """
    h = np.asarray(history, dtype=float).reshape(-1, 5)
    fig = new_figure((8.0, 5.0))
    ax_e, ax_g = fig.subplots(2, 1, sharex=True)
    step = np.arange(len(h))
    rounds = h[:, 0].astype(int)
    positive_e = bool(np.all(h[:, 2] > 0)) if len(h) else True
    positive_g = bool(np.all(h[:, 3] > 0)) if len(h) else True
    for i, r in enumerate(np.unique(rounds)):
        sel = rounds == r
        faces = int(h[sel, 4][0]) if sel.any() else 0
        c = ROUND_COLORS[i % len(ROUND_COLORS)]
        ax_e.plot(step[sel], h[sel, 2], color=c, lw=1.2, label=f"round {r} ({faces} faces)")
        ax_g.plot(step[sel], h[sel, 3], color=c, lw=1.0)
        if i > 0:
            for ax in (ax_e, ax_g):
                ax.axvline(step[sel][0] - 0.5, color="0.6", lw=0.8, ls="--")
    ax_e.set_yscale("log" if positive_e else "symlog")
    ax_g.set_yscale("log" if positive_g else "symlog")
    ax_e.set_ylabel("energy")
    ax_g.set_ylabel("|gradient| / sqrt(n)")
    ax_g.set_xlabel("iteration (all rounds)")
    ax_e.set_title(title)
    if len(h):
        ax_e.legend(loc="best", fontsize=8)
    for ax in (ax_e, ax_g):
        ax.grid(True, which="major", color="0.9")
    fig.tight_layout()
    save_figure(fig, path)


def symmetric_color_limit(values: np.ndarray) -> float:
    """Half-width of a colour range centred at 0 for ``values``: the 99th percentile of the finite
    ``|values|``, so a few extreme faces do not wash the rest out (their maximum if that percentile
    is 0, 1e-6 if all are 0, 1 if none is finite)."""
    finite = np.asarray(values, float)
    finite = finite[np.isfinite(finite)]
    if not finite.size:
        return 1.0
    lim = float(np.percentile(np.abs(finite), 99))
    if lim > 0:
        return lim
    top = float(np.max(np.abs(finite)))
    return top if top > 0 else 1e-6


def plot_uv_pieces(uv: np.ndarray, F: np.ndarray, piece: np.ndarray, values: np.ndarray, path: Path,
                   boundary_edges: np.ndarray | None = None, title: str = "", value_label: str = "value") -> None:
    """Write a PNG of flat pieces: faces filled by a per-face value on a diverging map centred at 0
    (range ±:func:`symmetric_color_limit`), piece outlines in black, each piece's number at its centre.

    Inputs: ``uv`` (n,2) vertex positions in the plane, ``F`` (m,3) faces, ``piece`` (m,) piece label
    per face, ``values`` (m,) the value per face (e.g. log area ratio), ``path`` the PNG,
    ``boundary_edges`` (b,2) vertex pairs drawn as outlines, ``title``, ``value_label`` the colour
    bar's label (the values' finite range is appended to it).
    """
    from matplotlib.collections import LineCollection, PolyCollection

    uv = np.asarray(uv, float)
    F = np.asarray(F, np.int64)
    la = np.asarray(values, float)
    piece = np.asarray(piece, np.int64)
    finite = la[np.isfinite(la)]
    lim = symmetric_color_limit(la)
    fig = new_figure((9.0, 6.0))
    ax = fig.add_subplot(111)
    coll = PolyCollection(uv[F], array=la, cmap="coolwarm", edgecolors="face", linewidths=0.1)
    coll.set_clim(-lim, lim)
    ax.add_collection(coll)
    if boundary_edges is not None and len(boundary_edges):
        be = np.asarray(boundary_edges, np.int64)
        ax.add_collection(LineCollection(uv[be], colors="k", linewidths=0.6))
    for p in np.unique(piece):
        c = uv[F[piece == p]].reshape(-1, 2).mean(axis=0)
        ax.text(c[0], c[1], str(int(p)), fontsize=6, ha="center", va="center", color="0.15")
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    pad = 0.02 * float((hi - lo).max() or 1.0)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title(title)
    extend = "both" if finite.size and float(np.max(np.abs(finite))) > lim else "neither"
    label = f"{value_label}  (range {finite.min():.3g} … {finite.max():.3g})" if finite.size else value_label
    fig.colorbar(coll, ax=ax, shrink=0.8, extend=extend, label=label)
    fig.tight_layout()
    save_figure(fig, path)
