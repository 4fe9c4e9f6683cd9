# yaml-language-server: $schema=../../schemas/taskgraph.schema.json
# The same search as v_block_decoupled.yaml, without decoupling: one subtask on (x, y, yaw) over
# the whole (0.4 m, 0.4 m, 2 pi) uncertainty, with the real mesh and face touches from the
# start. Compare success, simulated time, compute time and particles with the decoupled graph.
version: 1
name: fig8_v_block_flat
object:
  mesh: ../meshes/v_block.stl
  target: [0.0, 0.0, 0.025]   # the bottom of the V groove, on the block's axis of 180-degree symmetry
scene:
  table_height: 0.0
  workspace: {x: [0.0, 1.0], y: [-0.5, 0.5], z: [0.0, 0.4]}
probe: {radius: 0.005, touch_speed: 0.05, transit_speed: 0.25, overhead: 0.5}
tolerance: {radius: 0.005, at_least: 0.8}
limits: {max_actions: 150, max_time: 300}
spaces:
  C: {x: [0.3, 0.7], y: [-0.2, 0.2], yaw: [-3.1416, 3.1416]}
subtasks:
  S:
    space: C
    particles: 200000
    model: object
    actions: {face_touches: {faces: 12, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.1, alpha_length: 0.005}}
    selection: random
arcs:
  - {from: S, to: localized, when: {mass_within: {radius: 0.005, at_least: 0.8}}}
  - {from: S, to: failed, when: {time_over: 120}}   # the same budget as the decoupled graph
backend:
  sim: {point_noise: 0.001, normal_noise: 0.03, false_negative_rate: 0.1, grazing_angle: 75}
