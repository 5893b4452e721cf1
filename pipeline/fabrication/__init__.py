"""Shared fabrication helpers for the sheets stage: pieces and glued seams from a flattened mesh
(``pieces``), glue tabs (``tabs``), sheet presets and nesting (``nesting``), single-stroke text
(``strokefont``) and writers for DXF (``dxf``), SVG (``svg``) and PNG/PDF (``render``).

All geometry here is in millimetres, in the plane, with y up.
"""
