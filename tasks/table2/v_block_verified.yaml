# yaml-language-server: $schema=../../schemas/taskgraph.schema.json
# Table 2's v_block task (v_block.yaml) with verified localization: when the stop rule fires, V
# makes confirming touches aimed where the estimate and its alternatives predict different
# outcomes (selection confirm); localized only when two pass in a row (confirmed), else the
# failed touch is evidence and S carries on (refuted).
# Paper Section 7.1 / Table 2: localize v_block in (x, y, yaw) from an initial uncertainty of
# (0.1 m, 0.1 m, 1 rad) about the nominal pose (0.5 m, 0 m, 0 rad), touching its largest faces
# in the best-estimate pose, chosen at random. Stop at 80 % of the mass within 5 mm of the
# target: the top corner at +x +y.
version: 1
name: table2_v_block_verified
object:
  mesh: ../meshes/v_block.stl
  target: [0.0875, 0.075, 0.05]
scene:
  table_height: 0.0
  workspace: {x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.4]}
probe: {radius: 0.005, touch_speed: 0.05, transit_speed: 0.25, overhead: 0.5}
tolerance: {radius: 0.005, at_least: 0.8}
limits: {max_actions: 120, max_time: 900}
spaces:
  C: {x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-0.5, 0.5]}
subtasks:
  S:
    space: C
    particles: 20000
    model: object
    actions: {face_touches: {faces: 6, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.1, alpha_length: 0.005}}
    selection: random
  V:
    space: C
    particles: 20000
    model: object
    actions: {face_touches: {faces: 6, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.1, alpha_length: 0.005}}
    selection: {confirm: {touches: 2}}
arcs:
  - {from: S, to: V, when: {mass_within: {radius: 0.005, at_least: 0.8}}}
  - {from: V, to: localized, when: confirmed}
  - {from: V, to: S, when: refuted}
start: S
backend:
  sim: {point_noise: 0.001, normal_noise: 0.03, false_negative_rate: 0.1, grazing_angle: 75}
