# yaml-language-server: $schema=../../schemas/taskgraph.schema.json
# A graph that ends in 6 DOF: the angle block sits on a fixture that may tilt it a little.
# S2 finds (x, y, yaw) with side touches as if it rested flat; once that is good to 1 cm, S6
# lifts the belief to all six DOFs (small z, roll and pitch ranges) and touches the sides and
# the top faces until the target is known to 5 mm. Too many misses in S6: back to S2.
version: 1
name: angle_block_6dof
object:
  mesh: ../meshes/angle_block.stl
  target: [0.0, 0.0, 0.15]
scene:
  table_height: 0.0
  workspace: {x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.45]}
probe: {radius: 0.005, touch_speed: 0.05, transit_speed: 0.25, overhead: 0.5}
tolerance: {radius: 0.005, at_least: 0.8}
limits: {max_actions: 120, max_time: 600}
spaces:
  C3: {x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-0.5, 0.5]}
  C6:
    x: [0.45, 0.55]
    y: [-0.05, 0.05]
    z: [-0.005, 0.005]
    roll: [-0.04, 0.04]
    pitch: [-0.04, 0.04]
    yaw: [-0.5, 0.5]
subtasks:
  S2:
    space: C3
    particles: 20000
    model: object
    actions: {face_touches: {faces: 6}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.1}}
    selection: random
  S6:
    space: C6
    particles: 60000
    model: object
    actions: {face_touches: {faces: 10, sides_only: false}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.1, sigma_contact: 0.0005, sigma_contact_angle: 0.002}}
    selection: random
arcs:
  - {from: S2, to: S6, when: {mass_within: {radius: 0.01, at_least: 0.6}}, transfer: lift}
  - {from: S6, to: localized, when: {mass_within: {radius: 0.005, at_least: 0.8}}}
  - {from: S6, to: S2, when: {misses_in_a_row: 5}, transfer: project}
  - {from: "*", to: failed, when: {actions_over: 60}}
start: S2
backend:
  sim: {point_noise: 0.001, normal_noise: 0.03, false_negative_rate: 0.1, grazing_angle: 75}
