# The LCLS injector, 13 variables (the paper's simulation study, Table "LCLS Simulation Parameter
# Ranges"): laser spot size and pulse length, solenoid, CQ01, SQ01, the two L0 phases and the six main
# quads; charge and RF amplitudes stay fixed. At LCLS the laser spot and pulse length are measured,
# not set, and the simulated IOC serves them read-only: this problem is for the in-process simulated
# machine (benchmarks) or an IOC that lets them be set. The first write to a read-only PV faults.
# Bounds: each lies 0.1 % of its range inside the published range (rounded inward), so that a machine
# whose drive limits are that range, rounded, accepts the box at START.
name: injector_13d
description: LCLS injector, 13-D simulation study, NN prior, EI, linear flattening
variables:
  - {name: "CAMR:IN20:186:R_DIST", unit: "um", low: 210.49, high: 499.71, atol: 0.29, rtol: 0.0, max_travel: 145.0}
  - {name: "Pulse_length", unit: "ps", low: 1.8235, high: 7.2665, atol: 0.0055, rtol: 0.0, max_travel: 2.73}
  - {name: "SOLN:IN20:121:BCTRL", unit: "kG*m", low: 0.37753, high: 0.49787, atol: 0.00012, rtol: 0.0, max_travel: 0.0605}
  - {name: "QUAD:IN20:121:BCTRL", unit: "kG", low: -0.020958, high: 0.020958, atol: 4.2e-05, rtol: 0.0, max_travel: 0.021}
  - {name: "QUAD:IN20:122:BCTRL", unit: "kG", low: -0.020958, high: 0.020958, atol: 4.2e-05, rtol: 0.0, max_travel: 0.021}
  - {name: "ACCL:IN20:300:L0A_PDES", unit: "deg", low: -24.965, high: 9.965, atol: 0.035, rtol: 0.0, max_travel: 17.5}
  - {name: "ACCL:IN20:400:L0B_PDES", unit: "deg", low: -24.965, high: 9.965, atol: 0.035, rtol: 0.0, max_travel: 17.5}
  - {name: "QUAD:IN20:361:BCTRL", unit: "kG", low: -4.3147, high: -1.0833, atol: 0.0032, rtol: 0.0, max_travel: 1.62}
  - {name: "QUAD:IN20:371:BCTRL", unit: "kG", low: 1.0943, high: 4.3067, atol: 0.0032, rtol: 0.0, max_travel: 1.61}
  - {name: "QUAD:IN20:425:BCTRL", unit: "kG", low: -7.5533, high: -1.0875, atol: 0.0065, rtol: 0.0, max_travel: 3.24}
  - {name: "QUAD:IN20:441:BCTRL", unit: "kG", low: -1.0693, high: 7.5513, atol: 0.0086, rtol: 0.0, max_travel: 4.32}
  - {name: "QUAD:IN20:511:BCTRL", unit: "kG", low: -1.0703, high: 7.5493, atol: 0.0086, rtol: 0.0, max_travel: 4.32}
  - {name: "QUAD:IN20:525:BCTRL", unit: "kG", low: -7.5515, high: -1.0865, atol: 0.0065, rtol: 0.0, max_travel: 3.24}
objective:
  name: total_size
  unit: um  # the OTR2 beam sizes are in µm
  pvs: {sx: "OTRS:IN20:571:XRMS", sy: "OTRS:IN20:571:YRMS"}
  expression: sqrt(sx**2 + sy**2) + abs(sx - sy)
  direction: minimize
  shots: 3
prior:
  model: injector
  weight: {kind: learned, spread: 0.5}  # the default (benchmarks/results/prior-study)
acquisition: {kind: ei}
initial:
  kind: random   # the paper's experiment: three random points
  n: 3
  seed: 0
steps: 30
end_action: restore
settle: {timeout: 30.0, poll: 0.05}
