# yaml-language-server: $schema=../../schemas/taskgraph.schema.json
# Table 2 against the physics probe (PyBullet: mu = 0.3, a 2 N stop threshold, a wrist F/T sensor's
# noise and bias; docs/physics.md). The filter's settings come from `actsense calibrate` on 20
# physics runs: friction tilts the measured normal up to atan mu toward the reversed motion (the
# arc normal model), the contact point is good to a fraction of a millimetre.
# As in paper Section 7.1 / Table 2: localize v_block in (x, y, yaw) from an initial uncertainty of
# (0.1 m, 0.1 m, 1 rad) about the nominal pose (0.5 m, 0 m, 0 rad), touching its largest faces
# in the best-estimate pose, chosen at random. Stop at 80 % of the mass within 5 mm of the
# target: the top corner at +x +y.
version: 1
name: physics_v_block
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
    inference: {particle_filter: {sigma_p: 0.0005, sigma_n: 0.021, friction: 0.3, normal_model: arc, normal_outlier: 0.075, alpha_length: 0.005}}
    selection: random
backend:
  physics: {friction: 0.3, force_threshold: 2.0, force_noise: 0.05, force_bias: 0.05, control_rate: 1000}
