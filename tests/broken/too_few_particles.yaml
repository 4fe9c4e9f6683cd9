# expect: 13:30: warning: fewer than one particle per 20 cells
version: 1
object:
  mesh: v_block.stl
  target: [0.0, 0.0, 0.025]
scene:
  workspace: {x: [0.0, 1.0], y: [-0.5, 0.5], z: [0.0, 0.4]}
spaces:
  C1: {x: [0.3, 0.7], y: [-0.2, 0.2]}
  C2: {x: [0.3, 0.7], y: [-0.2, 0.2], yaw: [-3.1416, 3.1416]}
subtasks:
  S1: {space: C1, model: {bounding_cylinder: object}, actions: zigzag, selection: sequential}
  S2: {space: C2, particles: 100, model: object, actions: {face_touches: {faces: 12}}, selection: random}
arcs:
  - {from: S1, to: S2, when: contact}
  - {from: S2, to: localized, when: {mass_within: {radius: 0.005, at_least: 0.8}}}
  - {from: S2, to: S1, when: {misses_in_a_row: 4}}
  - {from: "*", to: failed, when: {time_over: 120}}
start: S1
