"""SVG cut sheets at real size (width/height in mm, viewBox in mm, y flipped to SVG's downward axis).

One ``<g id="LAYER">`` per layer of :data:`~pipeline.fabrication.drawing.LAYERS`, in the drawing's
order (CUT last, inner contours first); closed contours are ``<polygon>`` elements (closed paths for
cutter software), open lines ``<polyline>``; the layers of
:data:`~pipeline.fabrication.drawing.FILLED_LAYERS` (registration marks) are filled, not stroked."""

from __future__ import annotations

from pathlib import Path

from pipeline.fabrication.drawing import FILLED_LAYERS, LAYERS, SheetDrawing


def write_svg(drawing: SheetDrawing, path: Path, stroke: float = 0.2) -> None:
    W, H = drawing.width, drawing.height
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<svg xmlns="http://www.w3.org/2000/svg" width="{W:.3f}mm" height="{H:.3f}mm" '
           f'viewBox="0 0 {W:.3f} {H:.3f}">']
    for name, polylines, closed in drawing.layers():
        _, rgb, _, dash, _ = LAYERS[name]
        style = f'fill="none" stroke="{rgb}" stroke-width="{stroke}" stroke-linejoin="round"'
        if name in FILLED_LAYERS:
            style = f'fill="{rgb}" stroke="none"'
        elif dash:
            style += f' stroke-dasharray="{dash}"'
        out.append(f'<g id="{name}" {style}>')
        for pl in polylines:
            pts = " ".join(f"{x:.4f},{H - y:.4f}" for x, y in pl)
            tag = "polygon" if closed else "polyline"
            out.append(f'<{tag} points="{pts}"/>')
        out.append("</g>")
    out.append("</svg>")
    Path(path).write_text("\n".join(out) + "\n")
