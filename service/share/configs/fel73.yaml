# fel73, the seed paper's high-dimensional study: maximize the FEL pulse energy with all 73
# quadrupoles of an LCLS-like hard-X-ray line (models/fel73/README.md), from 3 random initial points,
# with the NN prior trained on the tracking (shipped model fel73).
#
# Variables: every quad's BCTRL over its design ± 20 % (the simulated IOC's DRVL/DRVH). atol is 0.1 %
# of the range. max_travel is a quarter of the range (10 % of the design excitation): a step may move
# every quad, as a 73-D optimizer must, but no write jumps across the range, and the design (the
# prior's optimum) is reached from anywhere in the box in two steps.
# Acquisition: EI (LogEI), as in the paper's 73-D study. UCB's exploration weight beta would need
# tuning for d = 73 (its theory grows it with d), where sigma is near its prior value everywhere away
# from the few points; EI's trade-off comes from the data, and its log form stays finite far from them.
# Prior weight: fixed 1.0. The correlation-adaptive policy judges the prior by Pearson r on the run's
# points, which at the first suggestion are three random settings that mostly do not lase (machine
# and prior both near 0: r is noise). On the fel73 campaign's 30 starts that r ranged from -1.0 to
# 1.0 and would have switched the NN prior off (w = 0) before its first step in 11 of them.
# Prior-optimum starts: off. This NN prior is poor on the machine (r = 0.21 on random settings), and
# starting the acquisition search from its own optima holds the run there: in `heron bench fel73`
# (30 runs x 50 steps) the NN prior with them is behind the constant prior from step 5 and worse at step 50
# (p = 0.003); without them it is better at steps 1-20 (step 5: 1.46 against 0.19 mJ, 22 of 30 runs,
# p = 1e-04), level at step 50 in the paired test (p = 0.41), and better than with them in 23-24 of 30
# runs at steps 5-50. For the physics prior below, turn them back on (its step 1: 1.50 mJ).
# Physics prior instead: prior.model: sim:fel73 (the Cheetah tracking itself, nominal lattice), with
# recalibrate_every: 5, recalibrate_terms: [input_scales], recalibrate_l2: 1.0 to refit it online:
# quad calibration errors are scales, so a scale per quad is fitted (log loss, as `heron bench
# fel73`'s recalibrated arm does).
# Pulse energy fluctuates from shot to shot (SASE): 3 shots are averaged.
# Bounds: each lies 0.1 % of its range inside the published range (rounded inward), so that a machine
# whose drive limits are that range, rounded, accepts the box at START.
name: fel73
description: FEL pulse energy, 73 quads, NN prior (shipped fel73), EI, 3 random initial points
variables:
  - {name: "QUAD:IN20:631:BCTRL", unit: kG, low: 0.69285, high: 1.03835, atol: 0.00035, rtol: 0.0, max_travel: 0.0865}
  - {name: "QUAD:IN20:651:BCTRL", unit: kG, low: -1.44061, high: -0.96119, atol: 0.00048, rtol: 0.0, max_travel: 0.1201}
  - {name: "QUAD:IN20:731:BCTRL", unit: kG, low: 0.81281, high: 1.21819, atol: 0.00041, rtol: 0.0, max_travel: 0.1015}
  - {name: "QUAD:IN20:771:BCTRL", unit: kG, low: -1.37284, high: -0.91596, atol: 0.00046, rtol: 0.0, max_travel: 0.1144}
  - {name: "QUAD:LI21:131:BCTRL", unit: kG, low: 0.56729, high: 0.85031, atol: 0.00028, rtol: 0.0, max_travel: 0.0709}
  - {name: "QUAD:LI21:161:BCTRL", unit: kG, low: -1.16891, high: -0.77989, atol: 0.00039, rtol: 0.0, max_travel: 0.0975}
  - {name: "QUAD:LI21:211:BCTRL", unit: kG, low: 1.46754, high: 2.19946, atol: 0.00073, rtol: 0.0, max_travel: 0.1834}
  - {name: "QUAD:LI21:271:BCTRL", unit: kG, low: 1.23782, high: 1.85518, atol: 0.00062, rtol: 0.0, max_travel: 0.1546}
  - {name: "QUAD:LI21:278:BCTRL", unit: kG, low: -2.00073, high: -1.33487, atol: 0.00067, rtol: 0.0, max_travel: 0.1668}
  - {name: "QUAD:LI21:315:BCTRL", unit: kG, low: 1.5939, high: 2.3889, atol: 0.0008, rtol: 0.0, max_travel: 0.1991}
  - {name: "QUAD:LI21:335:BCTRL", unit: kG, low: -1.83788, high: -1.22632, atol: 0.00061, rtol: 0.0, max_travel: 0.1532}
  - {name: "QUAD:LI21:357:BCTRL", unit: kG, low: 0.97789, high: 1.46571, atol: 0.00049, rtol: 0.0, max_travel: 0.1222}
  - {name: "QUAD:LI21:401:BCTRL", unit: kG, low: -0.60289, high: -0.40231, atol: 0.0002, rtol: 0.0, max_travel: 0.0502}
  - {name: "QUAD:LI21:501:BCTRL", unit: kG, low: 0.64363, high: 0.96457, atol: 0.00032, rtol: 0.0, max_travel: 0.0804}
  - {name: "QUAD:LI21:601:BCTRL", unit: kG, low: -1.32625, high: -0.88495, atol: 0.00044, rtol: 0.0, max_travel: 0.1106}
  - {name: "QUAD:LI21:701:BCTRL", unit: kG, low: 1.12637, high: 1.68803, atol: 0.00056, rtol: 0.0, max_travel: 0.1407}
  - {name: "QUAD:LI21:801:BCTRL", unit: kG, low: -2.04971, high: -1.36769, atol: 0.00068, rtol: 0.0, max_travel: 0.1708}
  - {name: "QUAD:LI21:901:BCTRL", unit: kG, low: 1.60901, high: 2.41139, atol: 0.0008, rtol: 0.0, max_travel: 0.201}
  - {name: "QUAD:LI22:201:BCTRL", unit: kG, low: -2.77327, high: -1.85033, atol: 0.00092, rtol: 0.0, max_travel: 0.2312}
  - {name: "QUAD:LI22:301:BCTRL", unit: kG, low: 2.0917, high: 3.1349, atol: 0.001, rtol: 0.0, max_travel: 0.2614}
  - {name: "QUAD:LI22:401:BCTRL", unit: kG, low: -3.4966, high: -2.333, atol: 0.0012, rtol: 0.0, max_travel: 0.2915}
  - {name: "QUAD:LI22:501:BCTRL", unit: kG, low: 2.5744, high: 3.8584, atol: 0.0013, rtol: 0.0, max_travel: 0.3216}
  - {name: "QUAD:LI22:601:BCTRL", unit: kG, low: -4.22, high: -2.8158, atol: 0.0014, rtol: 0.0, max_travel: 0.3518}
  - {name: "QUAD:LI22:701:BCTRL", unit: kG, low: 3.0571, high: 4.5817, atol: 0.0015, rtol: 0.0, max_travel: 0.382}
  - {name: "QUAD:LI22:801:BCTRL", unit: kG, low: -4.9435, high: -3.2985, atol: 0.0016, rtol: 0.0, max_travel: 0.4121}
  - {name: "QUAD:LI22:901:BCTRL", unit: kG, low: 3.5398, high: 5.3052, atol: 0.0018, rtol: 0.0, max_travel: 0.4423}
  - {name: "QUAD:LI23:201:BCTRL", unit: kG, low: -5.6669, high: -3.7811, atol: 0.0019, rtol: 0.0, max_travel: 0.4724}
  - {name: "QUAD:LI23:301:BCTRL", unit: kG, low: 4.0226, high: 6.0286, atol: 0.002, rtol: 0.0, max_travel: 0.5026}
  - {name: "QUAD:LI23:401:BCTRL", unit: kG, low: -6.3903, high: -4.2639, atol: 0.0021, rtol: 0.0, max_travel: 0.5327}
  - {name: "QUAD:LI23:501:BCTRL", unit: kG, low: 4.5052, high: 6.752, atol: 0.0023, rtol: 0.0, max_travel: 0.5628}
  - {name: "QUAD:LI23:601:BCTRL", unit: kG, low: -7.1138, high: -4.7466, atol: 0.0024, rtol: 0.0, max_travel: 0.593}
  - {name: "QUAD:LI23:701:BCTRL", unit: kG, low: 4.9879, high: 7.4755, atol: 0.0025, rtol: 0.0, max_travel: 0.6231}
  - {name: "QUAD:LI23:801:BCTRL", unit: kG, low: -7.8371, high: -5.2293, atol: 0.0026, rtol: 0.0, max_travel: 0.6533}
  - {name: "QUAD:LI23:901:BCTRL", unit: kG, low: 5.4706, high: 8.199, atol: 0.0027, rtol: 0.0, max_travel: 0.6835}
  - {name: "QUAD:LI24:201:BCTRL", unit: kG, low: -8.5607, high: -5.7119, atol: 0.0029, rtol: 0.0, max_travel: 0.7136}
  - {name: "QUAD:LI24:301:BCTRL", unit: kG, low: 5.9532, high: 8.9224, atol: 0.003, rtol: 0.0, max_travel: 0.7438}
  - {name: "QUAD:LI24:401:BCTRL", unit: kG, low: -9.2842, high: -6.1946, atol: 0.0031, rtol: 0.0, max_travel: 0.774}
  - {name: "QUAD:LI24:501:BCTRL", unit: kG, low: 6.436, high: 9.6458, atol: 0.0032, rtol: 0.0, max_travel: 0.8041}
  - {name: "QUAD:LI24:601:BCTRL", unit: kG, low: -10.0075, high: -6.6773, atol: 0.0033, rtol: 0.0, max_travel: 0.8342}
  - {name: "QUAD:LI24:701:BCTRL", unit: kG, low: 4.2582, high: 6.3818, atol: 0.0021, rtol: 0.0, max_travel: 0.532}
  - {name: "QUAD:LI24:901:BCTRL", unit: kG, low: -9.7337, high: -6.4947, atol: 0.0032, rtol: 0.0, max_travel: 0.8114}
  - {name: "QUAD:LI25:201:BCTRL", unit: kG, low: 7.6497, high: 11.4649, atol: 0.0038, rtol: 0.0, max_travel: 0.9557}
  - {name: "QUAD:LI25:401:BCTRL", unit: kG, low: -5.6685, high: -3.7821, atol: 0.0019, rtol: 0.0, max_travel: 0.4726}
  - {name: "QUAD:LI25:601:BCTRL", unit: kG, low: 4.1479, high: 6.2167, atol: 0.0021, rtol: 0.0, max_travel: 0.5182}
  - {name: "QUAD:LI25:801:BCTRL", unit: kG, low: -6.1243, high: -4.0863, atol: 0.002, rtol: 0.0, max_travel: 0.5106}
  - {name: "QUAD:LI26:201:BCTRL", unit: kG, low: 8.6757, high: 13.0025, atol: 0.0043, rtol: 0.0, max_travel: 1.0839}
  - {name: "QUAD:LI26:301:BCTRL", unit: kG, low: -14.22, high: -9.488, atol: 0.0047, rtol: 0.0, max_travel: 1.1854}
  - {name: "QUAD:LI26:401:BCTRL", unit: kG, low: 10.0977, high: 15.1339, atol: 0.005, rtol: 0.0, max_travel: 1.2616}
  - {name: "QUAD:LI26:501:BCTRL", unit: kG, low: -14.121, high: -9.422, atol: 0.0047, rtol: 0.0, max_travel: 1.1772}
  - {name: "QUAD:LI26:601:BCTRL", unit: kG, low: 11.9872, high: 17.9658, atol: 0.006, rtol: 0.0, max_travel: 1.4977}
  - {name: "QUAD:LI26:701:BCTRL", unit: kG, low: -16.3192, high: -10.8886, atol: 0.0054, rtol: 0.0, max_travel: 1.3604}
  - {name: "QUAD:LI26:801:BCTRL", unit: kG, low: 10.6684, high: 15.989, atol: 0.0053, rtol: 0.0, max_travel: 1.3329}
  - {name: "QUAD:LI26:901:BCTRL", unit: kG, low: -15.863, high: -10.5842, atol: 0.0053, rtol: 0.0, max_travel: 1.3223}
  - {name: "QUAD:LI27:201:BCTRL", unit: kG, low: 5.964, high: 8.9384, atol: 0.003, rtol: 0.0, max_travel: 0.7451}
  - {name: "QUAD:LI27:401:BCTRL", unit: kG, low: -9.4077, high: -6.2771, atol: 0.0031, rtol: 0.0, max_travel: 0.7842}
  - {name: "QUAD:LI27:601:BCTRL", unit: kG, low: 6.5902, high: 9.877, atol: 0.0033, rtol: 0.0, max_travel: 0.8234}
  - {name: "QUAD:LI27:801:BCTRL", unit: kG, low: -10.3461, high: -6.9033, atol: 0.0034, rtol: 0.0, max_travel: 0.8625}
  - {name: "QUAD:LI28:201:BCTRL", unit: kG, low: 7.2164, high: 10.8154, atol: 0.0036, rtol: 0.0, max_travel: 0.9016}
  - {name: "QUAD:LI28:401:BCTRL", unit: kG, low: -11.2846, high: -7.5294, atol: 0.0038, rtol: 0.0, max_travel: 0.9407}
  - {name: "QUAD:LI28:601:BCTRL", unit: kG, low: 7.8426, high: 11.7538, atol: 0.0039, rtol: 0.0, max_travel: 0.9798}
  - {name: "QUAD:LI28:801:BCTRL", unit: kG, low: -12.2231, high: -8.1555, atol: 0.0041, rtol: 0.0, max_travel: 1.0189}
  - {name: "QUAD:LI29:201:BCTRL", unit: kG, low: 8.4687, high: 12.6923, atol: 0.0042, rtol: 0.0, max_travel: 1.0581}
  - {name: "QUAD:LI29:401:BCTRL", unit: kG, low: -13.1616, high: -8.7818, atol: 0.0044, rtol: 0.0, max_travel: 1.0972}
  - {name: "QUAD:LI29:601:BCTRL", unit: kG, low: 9.0948, high: 13.6308, atol: 0.0045, rtol: 0.0, max_travel: 1.1363}
  - {name: "QUAD:LI29:801:BCTRL", unit: kG, low: -14.1, high: -9.408, atol: 0.0047, rtol: 0.0, max_travel: 1.1754}
  - {name: "QUAD:LI30:201:BCTRL", unit: kG, low: 9.721, high: 14.5692, atol: 0.0049, rtol: 0.0, max_travel: 1.2145}
  - {name: "QUAD:LI30:401:BCTRL", unit: kG, low: -15.0385, high: -10.0341, atol: 0.005, rtol: 0.0, max_travel: 1.2536}
  - {name: "QUAD:LI30:601:BCTRL", unit: kG, low: 10.3471, high: 15.5077, atol: 0.0052, rtol: 0.0, max_travel: 1.2927}
  - {name: "QUAD:LI30:801:BCTRL", unit: kG, low: -15.9769, high: -10.6603, atol: 0.0053, rtol: 0.0, max_travel: 1.3319}
  - {name: "QUAD:LTUH:620:BCTRL", unit: kG, low: 23.027, high: 34.511, atol: 0.012, rtol: 0.0, max_travel: 2.877}
  - {name: "QUAD:LTUH:640:BCTRL", unit: kG, low: -77.181, high: -51.498, atol: 0.026, rtol: 0.0, max_travel: 6.4339}
  - {name: "QUAD:LTUH:660:BCTRL", unit: kG, low: 39.84, high: 59.71, atol: 0.02, rtol: 0.0, max_travel: 4.9775}
  - {name: "QUAD:LTUH:680:BCTRL", unit: kG, low: -90.215, high: -60.194, atol: 0.03, rtol: 0.0, max_travel: 7.5204}
objective:
  name: pulse_energy
  pvs: {E: "GDET:FEE1:241:ENRC"}
  expression: E
  direction: maximize
  shots: 3
prior:
  model: fel73
  weight: {kind: fixed, w: 1.0}
  optimum_starts: false
acquisition: {kind: ei}
initial:
  kind: random
  n: 3
  seed: 0
steps: 50
end_action: restore
settle: {timeout: 30.0, poll: 0.05}
