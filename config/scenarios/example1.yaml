name: example1
model:
  F: [[1.0]]
  Q: [[1.0]]           # actual process noise covariance
  Q_nominal: [[2.0]]   # what the filter is told (Q^u)
initial:
  x0: [0.0]
  P0: [[4.0]]          # Sigma_{0|0}, shared by the three indices
sensors:               # sensor ids are 1..N, in this order
  - {H: [[1.0]], R: [[1.0]], R_nominal: [[1.0]]}
  - {H: [[1.0]], R: [[1.0]], R_nominal: [[1.0]]}
  - {H: [[1.0]], R: [[0.1]], R_nominal: [[0.11]]}
topology:
  edges: [[1, 2], [2, 3]]   # undirected links between sensor ids
  weights: metropolis       # or an explicit N x N matrix
consensus_rounds: 2         # L
