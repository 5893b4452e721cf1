# spot for a laser cutter (card or thin plywood): A3 landscape, kerf compensation, no tabs (edge-to-edge
# taping or gluing), engrave-by-colour layers (CUT red, SCORE blue, LABEL green). Same flow as default.yaml.
name: sheets_laser

coarsen:
  target_faces: 1500
  remesh_iterations: 8

develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 200}
    - {energy: cov, optimizer: lbfgs, max_iterations: 200, subdivide_before: true}
  min_angle_deg: 3.0

sheets:
  scale: {fit: 300, axis: longest}
  sheet: A3
  landscape: true
  margin: 5.0
  kerf: 0.15                          # outlines grow by kerf/2
  gap: 2.0                            # at least the kerf
  tabs: false
  score_tolerance_deg: 5.0
