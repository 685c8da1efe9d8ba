# Broken: the sensor list is empty.
name: broken
model:
  F: [[1.0]]
  Q: [[1.0]]
  Q_nominal: [[2.0]]
initial:
  x0: [0.0]
  P0: [[4.0]]
sensors: []
topology:
  edges: []
  weights: metropolis
consensus_rounds: 2
