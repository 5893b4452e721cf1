# spot as a card model for a Silhouette/Cricut cutting plotter: 12×12 in mat, blade-friendly dashed
# fold lines (most plotters ignore DXF linetypes), glue tabs, edge IDs. Same flow as default.yaml.
name: sheets_plotter

coarsen:
  target_faces: 1500
  remesh_iterations: 8

develop:                    # thesis §7.3: flow coarse, 4-1 subdivide, flow again, then polish
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 60}
    - {energy: cov, optimizer: lbfgs, max_iterations: 300, subdivide_before: true}
    - {energy: cov, optimizer: lbfgs, max_iterations: 200, defect_weight: 1000, defect_cutoff: 0.05}
  min_angle_deg: 3.0
  orientation_weight: 10
  orientation_limit_deg: 60
  fidelity: 1.0e+7
  fidelity_tolerance: 0.01
  snap_cutoff: 0.01
  snap_iterations: 30

cut:
  measure: angle_defect     # cut where |K| > epsilon rad: the intrinsic obstruction to flattening (the
  epsilon: 0.001            # develop snap leaves flat-but-bent stars with energy > 0; see stages/cut.py)

sheets:
  scale: {fit: 180, axis: longest}   # mm along the model's longest axis
  sheet: mat12x12
  margin: 12.7                        # half an inch: the mat's unusable border
  gap: 2.0
  tab_height: 5.0
  crease_deg: 20.0                    # score creases only; gentler bends are rolled, not folded
  registration_marks: false           # true: print-and-cut marks in the corners (print the PDF, then cut)
  dashed_folds: true
  dash: 3.0
  dash_gap: 2.0
