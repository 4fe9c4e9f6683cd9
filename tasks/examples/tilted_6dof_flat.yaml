# yaml-language-server: $schema=../../schemas/taskgraph.schema.json
# The flat counterpart of tilted_6dof.yaml (docs/tilt-6dof.md): the same part, fixture, ranges,
# target and sensor, localized by one 6-DOF filter over the whole prior, touching the top face
# and the four sides in the best-estimate pose. Eq. 1 counts the prior at 20 x 20 x 4 x 12 x 12
# x 20 = 4.6 million cells (5 mm, 0.05 rad); 240,000 particles is just over one per 20 cells,
# the fewest the engine's check (`actsense validate`) lets pass without a warning. Both files stop
# after 60 touches in all.
version: 1
name: tilted_6dof_flat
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
  FULL:
    x: [0.45, 0.55]
    y: [-0.05, 0.05]
    z: [0.05, 0.07]
    roll: [-0.3, 0.3]
    pitch: [-0.3, 0.3]
    yaw: [-0.5, 0.5]
subtasks:
  S:
    space: FULL
    particles: 240000
    model: object
    actions: {face_touches: {faces: 5, sides_only: false, standoff: 0.05, overshoot: 0.06}}
    # the decoupled graph's F filter, the same measurement model and stop rule
    inference: {particle_filter: {sigma_p: 0.002, sigma_n: 0.05, alpha_length: 0.005, sigma_contact: 0.0005, sigma_contact_angle: 0.002}}
    selection: random
arcs:
  - {from: S, to: localized, when: {mass_within: {radius: 0.005, at_least: 0.9}}}
  - {from: S, to: failed, when: {actions_over: 60}}
start: S
backend:
  sim: {point_noise: 0.001, normal_noise: 0.03, false_negative_rate: 0.1, grazing_angle: 75}
