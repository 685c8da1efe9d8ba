name: case5
description: >-
  Section VI, Case 5 of the paper: "Consider Delta R_i != 0 and Delta Q != 0.
  The noise covariances are selected as Q^u = 20 and R^u_i = 20, i = 1,...,5.
  The fusion step is set as L = 5, and the initial estimation error covariances
  are chosen as Sigma_{i,0|0} = Sigma^f_{i,0|0} = Sigma^t_{i,0|0} = 20." The paper
  follows the time step k: for all k > 0, Phi > Phi^f > Phi^t and
  Sigma^f >= Sigma^t >= Sigma, all converging to the solutions of the DLEs.
  Common to all cases: F = 2, Q = 10, H_i = 1, R_i = 10, Sigma_{i,0|0} = 20,
  five sensors with Metropolis weights. The paper's topology is only a figure;
  the tree 1-2, 2-4, 3-4, 4-5 is one of three graphs that reproduce every
  transition the text states, and the simplest.
  steps is 30, not more, on purpose: with F = 2 the truth grows like 2^k, and
  beyond about 40 steps the float64 rounding of x_k exceeds the measurement
  noise, so simulated errors would no longer follow Sigma^t.
steps: 30
model:
  F: [[2.0]]
  Q: [[10.0]]
  Q_nominal: [[20.0]]
initial:
  x0: [0.0]
  P0: [[20.0]]
sensors:
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
  - {H: [[1.0]], R: [[10.0]], R_nominal: [[20.0]]}
topology:
  edges: [[1, 2], [2, 4], [3, 4], [4, 5]]
  weights: metropolis
consensus_rounds: 5
