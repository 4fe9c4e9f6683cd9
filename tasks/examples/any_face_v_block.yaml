# yaml-language-server: $schema=../../schemas/taskgraph.schema.json
# Issue 22: the v-block put down on any of its stable faces (drawn with trimesh's
# probabilities), somewhere in a 10 cm square at any yaw. The resting face is a discrete DOF of
# the space (`face: any`). FACE tells the faces apart on the cheap bounding box, touched from
# above and from the sides: the heights of the resting poses differ (50, 150 and 175 mm). POSE
# localizes x, y and yaw on the real mesh, keeping what FACE learnt of the face and telling
# apart the two 50 mm faces (the V groove up or down). Three misses in a row in POSE mean the
# hypothesis, its face included, is wrong: back to FACE afresh (backtracking).
# Faces 3 and 4 (and 5 and 6) are one face turned by the block's half-turn symmetry: touch
# cannot tell them apart, so they count together; the target sits on that symmetry axis.
version: 1
name: any_face_v_block
object:
  mesh: ../meshes/v_block.stl
  target: [0.0, 0.0, 0.025]   # the bottom of the V groove, on the block's axis of 180-degree symmetry
scene:
  table_height: 0.0
  workspace: {x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.4]}
probe: {radius: 0.005, touch_speed: 0.05, transit_speed: 0.25, overhead: 0.5}
tolerance: {radius: 0.005, at_least: 0.8}
limits: {max_actions: 150, max_time: 600}
spaces:
  C: {x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-3.1416, 3.1416], face: any}
subtasks:
  FACE:
    space: C
    particles: 20000
    model: {bounding_box: object}
    actions: {face_touches: {faces: 6, sides_only: false, standoff: 0.03, overshoot: 0.06}}
    # the box is bigger than the block: a touch from above may end 25 mm down in the groove
    inference: {particle_filter: {sigma_p: 0.015, sigma_n: 0.8, alpha_length: 0.01}}
    selection: random
  POSE:
    space: C
    particles: 40000
    model: object
    actions: {face_touches: {faces: 12, sides_only: false, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.1, alpha_length: 0.005}}
    selection: random
arcs:
  - {from: FACE, to: POSE, when: {face_decided: 0.95}}
  - {from: FACE, to: POSE, when: {actions_over: 6}}
  - {from: POSE, to: localized, when: mass_within}
  - {from: POSE, to: FACE, when: {misses_in_a_row: 3}, transfer: reset}
start: FACE
backend:
  sim: {point_noise: 0.001, normal_noise: 0.03, false_negative_rate: 0.1, grazing_angle: 75}
