name: case1
description: >-
  Section VI, Case 1 of the paper: "Consider Delta Q = 0, R^u_i = 10, i = 1,3,4,
  R^u_2 = 12, and R^u_5 = 5." The paper sweeps the fusion step L; it reports
  Phi^t > Phi > Phi^f and Sigma^t > Sigma^f > Sigma for L < 5, and
  Phi^t > Phi^f > Phi and Sigma^t > Sigma > Sigma^f for L >= 5 (sensor 1).
  L = 5 here is the first L of the second regime.
  Common to all cases: F = 2, Q = 10, H_i = 1, R_i = 10, Sigma_{i,0|0} = 20,
  five sensors with Metropolis weights. The paper's topology is only a figure;
  the tree 1-2, 2-4, 3-4, 4-5 is one of three graphs that reproduce every
  transition the text states, and the simplest.
model:
  F: [[2.0]]
  Q: [[10.0]]
  Q_nominal: [[10.0]]
initial:
  x0: [0.0]
  P0: [[20.0]]
sensors:
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[12.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[5.0]]}
topology:
  edges: [[1, 2], [2, 4], [3, 4], [4, 5]]
  weights: metropolis
consensus_rounds: 5
