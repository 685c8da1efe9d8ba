name: case4
description: >-
  Section VI, Case 4 of the paper: "Consider Delta R_i >= 0 and Delta Q != 0.
  The noise covariances are selected as Q^u = 20, R^u_i = 10, i = 1,3,5, and
  R^u_i = 20, i = 2,4." For L >= 9 it reports Phi^t <= Phi^f <= Phi, Phi^ts >= 0
  and Sigma <= Sigma^t <= Sigma^f; for L < 9 Sigma <= Sigma^f <= Sigma^t.
  L = 9 here is the first L of the first regime.
  Common to all cases: F = 2, Q = 10, H_i = 1, R_i = 10, Sigma_{i,0|0} = 20,
  five sensors with Metropolis weights. The paper's topology is only a figure;
  the tree 1-2, 2-4, 3-4, 4-5 is one of three graphs that reproduce every
  transition the text states, and the simplest.
model:
  F: [[2.0]]
  Q: [[10.0]]
  Q_nominal: [[20.0]]
initial:
  x0: [0.0]
  P0: [[20.0]]
sensors:
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
topology:
  edges: [[1, 2], [2, 4], [3, 4], [4, 5]]
  weights: metropolis
consensus_rounds: 9
