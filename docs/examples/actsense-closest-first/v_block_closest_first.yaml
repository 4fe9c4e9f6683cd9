# The Table 2 v-block, with the plugin's selector: install the plugin first
# (pip install docs/examples/actsense-closest-first).
version: 1
name: v_block_closest_first
object:
  mesh: ../../../tasks/meshes/v_block.stl
  target: [0.0875, 0.075, 0.05]
scene:
  workspace: {x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.4]}
spaces:
  C: {x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-0.5, 0.5]}
subtasks:
  S:
    space: C
    particles: 3000
    actions: {face_touches: {faces: 6, standoff: 0.03, overshoot: 0.04}}
    selection: {closest_first: {candidates: 3, max_time: 6.0}}
