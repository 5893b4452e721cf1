"""Single-stroke text (pens and blades cannot draw filled fonts): Hershey's "futural" strokes from the
``hershey-fonts`` package, returned as open polylines in millimetres."""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=1)
def _font():
    from HersheyFonts import HersheyFonts

    font = HersheyFonts()
    font.load_default_font("futural")
    return font


@lru_cache(maxsize=4096)
def _unit_strokes(text: str) -> tuple[tuple[np.ndarray, ...], float]:
    """Strokes of ``text`` with cap height 1, baseline y = 0, starting at x = 0; and the advance width."""
    font = _font()
    opts = font.render_options
    cap, base = opts["cap_line"], opts["base_line"]
    unit = float(base - cap)
    strokes: list[list[tuple[float, float]]] = []
    for (x0, y0), (x1, y1) in font.lines_for_text(text):
        p0 = (x0 / unit, (base - y0) / unit)
        p1 = (x1 / unit, (base - y1) / unit)
        if strokes and strokes[-1][-1] == p0:
            strokes[-1].append(p1)
        else:
            strokes.append([p0, p1])
    arrays = tuple(np.array(s, dtype=np.float64) for s in strokes)
    xs = np.concatenate([a[:, 0] for a in arrays]) if arrays else np.zeros(1)
    return arrays, float(xs.max() - xs.min()) if arrays else 0.0


def text_size(text: str, height: float) -> tuple[float, float]:
    """(width, height) of the text's strokes at cap height ``height``."""
    strokes, width = _unit_strokes(text)
    return width * height, height


def text_strokes(text: str, height: float, center=(0.0, 0.0), angle: float = 0.0) -> list[np.ndarray]:
    """Open polylines (k,2) drawing ``text`` with cap height ``height``, centred on ``center``,
    rotated by ``angle`` radians (reading direction)."""
    strokes, _ = _unit_strokes(text)
    if not strokes:
        return []
    allpts = np.concatenate(strokes)
    mid = 0.5 * (allpts.min(axis=0) + allpts.max(axis=0))
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s], [s, c]])
    return [((a - mid) * height) @ R.T + np.asarray(center, dtype=np.float64) for a in strokes]
