name: cv2d
description: >-
  2-D constant-velocity target, state [px, vx, py, vy], sampling time dt = 0.5,
  white-acceleration process noise with intensity q = 0.5 (per axis
  q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]). Six sensors on the ring 1-2-3-4-5-6-1:
  odd sensors measure only px, even sensors only py, so no single sensor can
  observe the state, while the network as a whole can. The filters are told
  Q^u = 0.5 Q (too small) and R^u_i that are too small for sensors 1, 3 and 6,
  too large for 2 and 4, and right for 5.
steps: 100
model:
  # dt = 0.5
  F:
    - [1.0, 0.5, 0.0, 0.0]
    - [0.0, 1.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0, 0.5]
    - [0.0, 0.0, 0.0, 1.0]
  # q * dt^3 / 3 = 0.0208333..., q * dt^2 / 2 = 0.0625, q * dt = 0.25
  Q:
    - [0.020833333333333332, 0.0625, 0.0, 0.0]
    - [0.0625, 0.25, 0.0, 0.0]
    - [0.0, 0.0, 0.020833333333333332, 0.0625]
    - [0.0, 0.0, 0.0625, 0.25]
  Q_nominal:
    - [0.010416666666666666, 0.03125, 0.0, 0.0]
    - [0.03125, 0.125, 0.0, 0.0]
    - [0.0, 0.0, 0.010416666666666666, 0.03125]
    - [0.0, 0.0, 0.03125, 0.125]
initial:
  x0: [0.0, 1.0, 0.0, -1.0]
  P0: {diag: [10.0, 4.0, 10.0, 4.0]}
sensors:
  - {H: [[1.0, 0.0, 0.0, 0.0]], R: 0.5, R_nominal: 0.25}
  - {H: [[0.0, 0.0, 1.0, 0.0]], R: 0.8, R_nominal: 1.2}
  - {H: [[1.0, 0.0, 0.0, 0.0]], R: 1.1, R_nominal: 0.8}
  - {H: [[0.0, 0.0, 1.0, 0.0]], R: 1.4, R_nominal: 2.0}
  - {H: [[1.0, 0.0, 0.0, 0.0]], R: 1.7, R_nominal: 1.7}
  - {H: [[0.0, 0.0, 1.0, 0.0]], R: 2.0, R_nominal: 1.5}
topology:
  edges: [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]]
  weights: metropolis
consensus_rounds: 3
