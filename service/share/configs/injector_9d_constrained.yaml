# The LCLS injector, 9 variables, as injector_9d, with a limit on the beam's quality: the normalized
# horizontal emittance must stay below 1.0 um while the spot is made round and small. The limit is the
# median emittance of the best 5 % (by the objective) of 20,000 uniform settings of the simulated
# injector, so half of the best region and 63 % of the box break it (`heron bench constrained` shows
# the same rule on a mismatched machine). The constraint has a GP of its own, with the surrogate's
# emittance as its prior mean, weighted by how well it correlates with the measured values.
# Bounds: each lies 0.1 % of its range inside the published range (rounded inward), so that a machine
# whose drive limits are that range, rounded, accepts the box at START.
name: injector_9d_constrained
description: LCLS injector, 9-D, NN prior, EI, emittance below 1.0 um
variables:
  - {name: "SOLN:IN20:121:BCTRL", unit: "kG*m", low: 0.479002, high: 0.480998, atol: 0.00012, rtol: 0.0, max_travel: 0.001}
  - {name: "QUAD:IN20:121:BCTRL", unit: "kG", low: -0.014966, high: 0.018966, atol: 4.2e-05, rtol: 0.0, max_travel: 0.017}
  - {name: "QUAD:IN20:122:BCTRL", unit: "kG", low: -0.020973, high: 0.005973, atol: 4.2e-05, rtol: 0.0, max_travel: 0.0135}
  - {name: "QUAD:IN20:361:BCTRL", unit: "kG", low: -4.3157, high: -2.0823, atol: 0.0032, rtol: 0.0, max_travel: 1.12}
  - {name: "QUAD:IN20:371:BCTRL", unit: "kG", low: 1.2746, high: 3.8434, atol: 0.0032, rtol: 0.0, max_travel: 1.29}
  - {name: "QUAD:IN20:425:BCTRL", unit: "kG", low: -3.7043, high: -1.0837, atol: 0.0065, rtol: 0.0, max_travel: 1.31}
  - {name: "QUAD:IN20:441:BCTRL", unit: "kG", low: -1.0735, high: 3.3365, atol: 0.0086, rtol: 0.0, max_travel: 2.21}
  - {name: "QUAD:IN20:511:BCTRL", unit: "kG", low: 0.041, high: 6.937, atol: 0.0086, rtol: 0.0, max_travel: 3.46}
  - {name: "QUAD:IN20:525:BCTRL", unit: "kG", low: -5.4746, high: -1.0844, atol: 0.0065, rtol: 0.0, max_travel: 2.2}
objective:
  name: total_size
  unit: um  # the OTR2 beam sizes are in µm
  pvs: {sx: "OTRS:IN20:571:XRMS", sy: "OTRS:IN20:571:YRMS"}
  expression: sqrt(sx**2 + sy**2) + abs(sx - sy)
  direction: minimize
  shots: 3
prior:
  model: injector
  weight: {kind: learned, spread: 0.5}  # m' = w·m + c, w in [0, 1] fitted; w = 0 while r <= 0 (from 10 points)
constraints:
  - name: emit_x
    pvs: {ex: norm_emit_x}         # the simulated injector serves the surrogate's output under its name (m)
    expression: ex * 1e6           # um
    below: 1.0
    critical: false                # a violation is learned from, not a fault
    prior:
      outputs: {ex: norm_emit_x}
      weight: {kind: correlation, w0: 0.2, initial: 1.0}
acquisition: {kind: ei}
initial:
  kind: random   # the paper's experiment: three random points
  n: 3
  seed: 0
steps: 20
end_action: set_best
settle: {timeout: 30.0, poll: 0.05}
