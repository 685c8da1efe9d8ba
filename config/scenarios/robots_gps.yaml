name: robots_gps
description: >-
  Four robots on a line (path graph 1-2-3-4) track a target moving in the plane. Each
  robot measures the target's 2-D position as a geometry_msgs/msg/PointStamped on
  /robot<i>/target (fields point.x, point.y); the target is a constant-velocity model
  (state px, vx, py, vy) with dt = 0.1 s, one step per 0.1 s timing period. The filters
  are told acceleration variance q = 1.0 and R^u_i near 1.0 m^2; the actual q = 1.5 and
  the actual R_i (0.8 to 1.3 m^2) are given only so that the scenario can be simulated and
  analysed: a real deployment does not know them and would leave model.constant_velocity.q_actual
  and every R out. The estimate is published in frame map (position 0, 2; velocity 1, 3).
steps: 60
timing:
  period: 0.1
model:
  constant_velocity:
    dims: 2          # state (px, vx, py, vy)
    dt: 0.1          # = timing.period
    q: 1.0           # nominal acceleration variance: Q^u
    q_actual: 1.5    # actual Q (leave out on real sensors)
initial:
  x0: [0.0, 1.0, 0.0, 0.5]
  P0: {diag: [4.0, 1.0, 4.0, 1.0]}
sensors:
  - H: [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    R: 0.8
    R_nominal: 1.0
    input: {topic: /robot1/target, type: geometry_msgs/msg/PointStamped, fields: [point.x, point.y]}
  - H: [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    R: 1.3
    R_nominal: 1.1
    input: {topic: /robot2/target, type: geometry_msgs/msg/PointStamped, fields: [point.x, point.y]}
  - H: [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    R: 1.0
    R_nominal: 0.9
    input: {topic: /robot3/target, type: geometry_msgs/msg/PointStamped, fields: [point.x, point.y]}
  - H: [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    R: 1.2
    R_nominal: 1.2
    input: {topic: /robot4/target, type: geometry_msgs/msg/PointStamped, fields: [point.x, point.y]}
topology:
  edges: [[1, 2], [2, 3], [3, 4]]
  weights: metropolis
consensus_rounds: 3
output:
  frame_id: map
  position: [0, 2]
  velocity: [1, 3]
