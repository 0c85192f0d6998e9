# ATLAS AMIS line: maximize the transmission to the target with the five quadrupole currents
# (triplet Q1-Q3, doublet Q4-Q5), from one initial point, with UCB (beta = 2) and the NN prior trained
# on the 14N beam, as in the paper's 16O transfer experiment. The run aborts if the beam before the
# triplet (FC1) is lost, since then no setting of the quads can help.
# Bounds: each lies 0.1 % of its range inside the published range (rounded inward), so that a machine
# whose drive limits are that range, rounded, accepts the box at START.
name: amis
description: AMIS transmission, 5 quads, 14N-trained NN prior, UCB
variables:
  - {name: "AMIS:Q1:CURRENT", unit: A, low: 0.1, high: 99.9, atol: 0.1, rtol: 0.0, max_travel: 35.0}
  - {name: "AMIS:Q2:CURRENT", unit: A, low: 0.1, high: 99.9, atol: 0.1, rtol: 0.0, max_travel: 35.0}
  - {name: "AMIS:Q3:CURRENT", unit: A, low: 0.1, high: 99.9, atol: 0.1, rtol: 0.0, max_travel: 35.0}
  - {name: "AMIS:Q4:CURRENT", unit: A, low: 0.1, high: 99.9, atol: 0.1, rtol: 0.0, max_travel: 35.0}
  - {name: "AMIS:Q5:CURRENT", unit: A, low: 0.1, high: 99.9, atol: 0.1, rtol: 0.0, max_travel: 35.0}
objective:
  name: transmission
  pvs: {transmission: transmission}
  expression: transmission
  direction: maximize
  shots: 2
prior:
  model: amis_14N
  weight: {kind: fixed, w: 1.0}
acquisition: {kind: ucb, beta: 2.0}
initial: {kind: current}
steps: 15
abort:
  - {channel: "AMIS:FC1:CURRENT", below: 1.0}
end_action: set_best
settle: {timeout: 60.0, poll: 0.05}
