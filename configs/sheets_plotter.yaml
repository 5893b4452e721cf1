# spot as a card model for a Silhouette/Cricut cutting plotter: 12×12 in mat, blade-friendly dashed
# fold lines (most plotters ignore DXF linetypes), glue tabs, edge IDs. Same flow as default.yaml.
name: sheets_plotter

coarsen:
  target_faces: 1500
  remesh_iterations: 8

develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 200}
    - {energy: cov, optimizer: lbfgs, max_iterations: 200, subdivide_before: true}
  min_angle_deg: 3.0

sheets:
  scale: {fit: 180, axis: longest}   # mm along the model's longest axis
  sheet: mat12x12
  margin: 12.7                        # half an inch: the mat's unusable border
  gap: 2.0
  tab_height: 5.0
  score_tolerance_deg: 5.0            # score only the folds you can feel
  dashed_folds: true
  dash: 3.0
  dash_gap: 2.0
