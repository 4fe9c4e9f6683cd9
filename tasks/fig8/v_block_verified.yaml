# yaml-language-server: $schema=../../schemas/taskgraph.schema.json
# The fig8 graph (v_block_decoupled.yaml) with verified localization: when S2's stop rule fires,
# V makes one confirming touch, aimed where the estimate and its alternatives predict different
# outcomes (selection confirm); it is localized only if the touch lands where the estimate
# predicts (confirmed), else the touch is evidence and S2 carries on (refuted).
# Paper Section 7.2 / Figure 7: the v-block anywhere in (0.4 m, 0.4 m, 2 pi), found with the
# DOF-decoupling task graph. S1 searches (x, y) with the yaw-free bounding cylinder and zig-zag
# sweeps across the table; the first contact lifts the belief to (x, y, yaw), where S2 touches
# the faces of the real mesh in its best-estimate pose. Four misses in a row in S2 mean the
# hypothesis is wrong: back to S1 (backtracking), keeping what is known of (x, y).
# The block is symmetric under a half turn, so the target sits on that axis: a point off it
# could not be told from its mirror image by touch.
version: 1
name: fig8_v_block_verified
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
  C1: {x: [0.3, 0.7], y: [-0.2, 0.2]}
  C2: {x: [0.3, 0.7], y: [-0.2, 0.2], yaw: [-3.1416, 3.1416]}
subtasks:
  S1:
    space: C1
    particles: 5000
    model: {bounding_cylinder: object}
    actions: {zigzag: {spacing: auto, speed: 0.1}}
    # the cylinder is bigger than the block: contacts land up to 4 cm inside it, with normals
    # up to 40 degrees off the radial one; wide noise keeps the true pose in the belief
    inference: {particle_filter: {sigma_p: 0.04, sigma_n: 1.0, alpha_length: 0.02}}
    selection: sequential
  S2:
    space: C2
    particles: 60000
    model: object
    actions: {face_touches: {faces: 12, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.1, alpha_length: 0.005}}
    selection: random
  V:
    space: C2
    particles: 60000
    model: object
    actions: {face_touches: {faces: 12, standoff: 0.03, overshoot: 0.04}}
    inference: {particle_filter: {sigma_p: 0.005, sigma_n: 0.1, alpha_length: 0.005}}
    selection: {confirm: {candidates: 30, k: 2, touches: 3}}
arcs:
  - {from: S1, to: S2, when: contact, transfer: lift}
  - {from: S2, to: V, when: {mass_within: {radius: 0.005, at_least: 0.8}}}
  - {from: V, to: localized, when: confirmed}
  - {from: V, to: S2, when: refuted}
  - {from: S2, to: S1, when: {misses_in_a_row: 4}, transfer: project}
  - {from: "*", to: failed, when: {time_over: 120}}   # the paper: every trial took under 120 s
start: S1
backend:
  sim: {point_noise: 0.001, normal_noise: 0.03, false_negative_rate: 0.1, grazing_angle: 75}
