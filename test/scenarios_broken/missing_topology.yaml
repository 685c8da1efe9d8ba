# Broken: the topology section is missing.
name: broken
model:
  F: [[1.0]]
  Q: [[1.0]]
  Q_nominal: [[2.0]]
initial:
  x0: [0.0]
  P0: [[4.0]]
sensors:
  - {H: [[1.0]], R: [[1.0]], R_nominal: [[1.0]]}
  - {H: [[1.0]], R: [[1.0]], R_nominal: [[1.0]]}
  - {H: [[1.0]], R: [[0.1]], R_nominal: [[0.11]]}
consensus_rounds: 2
