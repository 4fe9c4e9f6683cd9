# yaml-language-server: $schema=../../schemas/taskgraph.schema.json
# Issue 22, full 6-DOF with large tilt, as a decoupled graph (docs/tilt-6dof.md). The solid
# rectangle (150 x 150 x 100 mm) is held by a fixture: a post under the centre of its bottom
# face, 50 to 70 mm tall (z, the bottom centre's height), that leans it up to 0.3 rad in roll
# and pitch; x, y and yaw have the Table 2 ranges. At that tilt the lowest bottom corner drops at
# most 43 mm below the bottom centre, so the part never reaches the table. On the physics probe
# the part has no mass (backend.physics.object_mass left out): it stays where the fixture holds
# it, whatever the probe pushes.
# T1 touches the top face (the one face up at any tilt) for z, roll and pitch, with x, y and yaw
# at the nominal pose; P1 finds x, y and yaw with side touches, the tilt carried from T1's
# estimate; T2 touches the top face again, now with T1's error from the wrong yaw gone (the top
# face's normal depends on the yaw); F is one 6-DOF filter started about the carried estimates,
# touching the top and the sides until the target is known to 5 mm. Too many misses in F: back
# to P1, carrying F's tilt.
version: 1
name: tilted_6dof
object:
  mesh: ../meshes/solid_rectangle.stl
  target: [0.075, 0.075, 0.1]   # the top corner at +x +y
scene:
  table_height: 0.0
  workspace: {x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.45]}
probe: {radius: 0.005, touch_speed: 0.05, transit_speed: 0.25, overhead: 0.5}
tolerance: {radius: 0.005, at_least: 0.9}
limits: {max_actions: 60, max_time: 900}
spaces:
  TILT: {z: [0.05, 0.07], roll: [-0.3, 0.3], pitch: [-0.3, 0.3], fixed: {x: 0.5, y: 0.0, yaw: 0.0}}
  POSE: {x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-0.5, 0.5], fixed: {z: 0.06}}
  FULL:
    x: [0.45, 0.55]
    y: [-0.05, 0.05]
    z: [0.05, 0.07]
    roll: [-0.3, 0.3]
    pitch: [-0.3, 0.3]
    yaw: [-0.5, 0.5]
subtasks:
  T1:
    space: TILT
    particles: 5000
    model: object
    actions: {face_touches: {faces: 1, sides_only: false, standoff: 0.05, overshoot: 0.06}}
    # x, y and yaw are not known yet: a top touch lands up to 2 cm off where the nominal pose
    # puts it, and its normal is off by the unknown yaw; wide noise keeps the truth in the belief
    inference: {particle_filter: {sigma_p: 0.01, sigma_n: 0.15}}
    selection: random
  P1:
    space: POSE
    particles: 20000
    model: object
    actions: {face_touches: {faces: 4, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.15, alpha_length: 0.005}}
    selection: random
  T2:
    space: TILT
    particles: 5000
    model: object
    actions: {face_touches: {faces: 1, sides_only: false, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.003, sigma_n: 0.1}}
    selection: random
  F:
    space: FULL
    particles: 30000
    model: object
    actions: {face_touches: {faces: 5, sides_only: false, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.002, sigma_n: 0.05, alpha_length: 0.005, sigma_contact: 0.0005, sigma_contact_angle: 0.002}}
    selection: random
arcs:
  - {from: T1, to: P1, when: {actions_over: 3}, transfer: carry}
  - {from: P1, to: T2, when: {mass_within: {radius: 0.015, at_least: 0.6}}, transfer: carry}
  - {from: T2, to: F, when: {actions_over: 3}, transfer: carry}
  - {from: F, to: localized, when: {mass_within: {radius: 0.005, at_least: 0.9}}}
  - {from: F, to: P1, when: {misses_in_a_row: 5}, transfer: carry}
  - {from: "*", to: failed, when: {actions_over: 40}}
start: T1
backend:
  sim: {point_noise: 0.001, normal_noise: 0.03, false_negative_rate: 0.1, grazing_angle: 75}
