"""DXF cut sheets: one file per sheet, millimetres, colour set on layer and entity (lasers map
operations by colour), closed LWPOLYLINEs for contours, no SPLINEs.

R2000 (default) stores ``$INSUNITS = 4`` (mm) and ``$MEASUREMENT = 1`` (metric). R12 cannot store
units: the R12 fallback writes 2-D POLYLINEs and says so in a TEXT on the non-plotting NOTES layer.
Entities follow the drawing's layer order (CUT last, inner contours first). The filled layers
(registration marks) get a solid HATCH inside their closed outline in R2000 (R12: the outline only).
Output bytes are deterministic (ezdxf's fixed metadata option).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.fabrication.drawing import FILLED_LAYERS, LAYERS, SheetDrawing

R12_NOTE = "DXF R12 cannot store units: all coordinates are millimetres"


def write_dxf(drawing: SheetDrawing, path: Path, version: str = "R2000") -> None:
    import ezdxf

    old = ezdxf.options.write_fixed_meta_data_for_testing
    ezdxf.options.write_fixed_meta_data_for_testing = True  # no dates or GUIDs: equal input, equal bytes
    try:
        _write(drawing, path, version)
    finally:
        ezdxf.options.write_fixed_meta_data_for_testing = old


def _write(drawing: SheetDrawing, path: Path, version: str) -> None:
    import ezdxf

    dxfversion = {"R2000": "R2000", "R12": "R12"}[version]
    doc = ezdxf.new(dxfversion, setup=["linetypes"], units=4)
    doc.header["$MEASUREMENT"] = 1
    doc.header["$EXTMIN"] = (0.0, 0.0, 0.0)
    doc.header["$EXTMAX"] = (drawing.width, drawing.height, 0.0)
    for name, (aci, _, ltype, _, plot) in LAYERS.items():
        layer = doc.layers.add(name, color=aci, linetype=ltype)
        if dxfversion != "R12" and not plot:
            layer.dxf.plot = 0
    msp = doc.modelspace()
    for name, polylines, closed in drawing.layers():
        aci, _, ltype, _, _ = LAYERS[name]
        attribs = {"layer": name, "color": aci, "linetype": ltype}
        for pl in polylines:
            pts = [(float(x), float(y)) for x, y in np.asarray(pl)]
            if dxfversion == "R12":
                msp.add_polyline2d(pts, close=closed, dxfattribs=attribs)
            else:
                msp.add_lwpolyline(pts, close=closed, dxfattribs=attribs)
                if name in FILLED_LAYERS and closed:
                    hatch = msp.add_hatch(color=aci, dxfattribs={"layer": name})
                    hatch.paths.add_polyline_path(pts, is_closed=True)
    if dxfversion == "R12":
        doc.layers.add("NOTES", color=7)
        msp.add_text(R12_NOTE, height=2.5, dxfattribs={"layer": "NOTES", "insert": (0.0, -5.0)})
    doc.saveas(path)
