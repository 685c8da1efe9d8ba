name: case3b
description: >-
  Section VI, Case 3 of the paper, second setting: "Consider Delta R_i = 0 and
  Delta Q != 0. The nominal process covariances are selected as Q^u = 20 and
  Q^u = 5 respectively." This file is Q^u = 5 (Delta Q < 0): the paper reports
  Sigma^f < Sigma, and Sigma^t > Sigma > Sigma^f as L tends to infinity.
  The paper sweeps L; L = 5 is a representative value.
  Common to all cases: F = 2, Q = 10, H_i = 1, R_i = 10, Sigma_{i,0|0} = 20,
  five sensors with Metropolis weights. The paper's topology is only a figure;
  the tree 1-2, 2-4, 3-4, 4-5 is one of three graphs that reproduce every
  transition the text states, and the simplest.
model:
  F: [[2.0]]
  Q: [[10.0]]
  Q_nominal: [[5.0]]
initial:
  x0: [0.0]
  P0: [[20.0]]
sensors:
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[10.0]]}
topology:
  edges: [[1, 2], [2, 4], [3, 4], [4, 5]]
  weights: metropolis
consensus_rounds: 5
