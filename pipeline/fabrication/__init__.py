"""What turns geometry into files a machine reads.

Cut sheets (the sheets stage; millimetres, in the plane, y up): pieces and glued seams from a
flattened mesh (``pieces``), splitting pieces too large for a sheet (``split``), glue tabs
(``tabs``), piece outlines with their tabs and cuttable contours (``outlines``), piece numbers and
seam IDs (``labels``), sheet presets and nesting (``nesting``), single-stroke text (``strokefont``),
the laid-out sheets and their JSON records (``drawing``) and writers for DXF (``dxf``), SVG (``svg``)
and PNG/PDF (``render``).

Flank milling (the milling stage; millimetres, in space): ruled B-spline surfaces through the rulings
of strip patches and their quality measures (``ruled_surface``), the boundary curves neighbouring
patches share so they sew into one shell (``rail_sharing``), the swarf tool positions and local checks
(``toolpath``), every cutter position against the whole model (``collision``), the CL program with its
runs, order, linking moves and CL files (``cl_program``), OCC faces, sewing, STEP/IGES export and the
file read back (``occ_export``), and the stage's numbers (``milling_metrics``).
"""
