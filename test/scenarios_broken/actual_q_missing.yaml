# Broken: the sensors give their actual R but the actual Q is not given.
name: broken_cv
timing:
  period: 0.1
model:
  constant_velocity: {dims: 2, dt: 0.1, q: 1.0}
initial:
  x0: [0.0, 0.0, 0.0, 0.0]
  P0: 1.0
sensors:
  - H: [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    R: 1.0
    R_nominal: 1.0
    input: {topic: /robot1/target, type: geometry_msgs/msg/PointStamped, fields: [point.x, point.y]}
  - H: [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    R: 1.0
    R_nominal: 1.0
    input: {topic: /robot2/target, type: geometry_msgs/msg/PointStamped, fields: [point.x, point.y]}
topology:
  edges: [[1, 2]]
  weights: metropolis
consensus_rounds: 1
output:
  frame_id: map
  position: [0, 2]
  velocity: [1, 3]
