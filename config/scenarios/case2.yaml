name: case2
description: >-
  Section VI, Case 2 of the paper: "Consider Delta Q = 0 and Delta R_i >= 0 ...
  R^u_i = 10, i = 1,3,5 and R^u_i = 20, i = 2,4." For L < 9 it reports
  Sigma^t > Sigma^f > Sigma, and for L >= 9 Phi > Phi^f > Phi^t and
  Sigma^f > Sigma^t > Sigma (sensor 1). L = 9 here is the first L of the second regime.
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
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
topology:
  edges: [[1, 2], [2, 4], [3, 4], [4, 5]]
  weights: metropolis
consensus_rounds: 9
