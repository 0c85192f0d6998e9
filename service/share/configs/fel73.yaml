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
name: fel73
description: FEL pulse energy, 73 quads, NN prior (shipped fel73), EI, 3 random initial points
variables:
  - {name: "QUAD:IN20:631:BCTRL", unit: kG, low: 0.6925, high: 1.0387, atol: 0.00035, rtol: 0.0, max_travel: 0.0865}
  - {name: "QUAD:IN20:651:BCTRL", unit: kG, low: -1.4411, high: -0.9607, atol: 0.00048, rtol: 0.0, max_travel: 0.1201}
  - {name: "QUAD:IN20:731:BCTRL", unit: kG, low: 0.8124, high: 1.2186, atol: 0.00041, rtol: 0.0, max_travel: 0.1015}
  - {name: "QUAD:IN20:771:BCTRL", unit: kG, low: -1.3733, high: -0.9155, atol: 0.00046, rtol: 0.0, max_travel: 0.1144}
  - {name: "QUAD:LI21:131:BCTRL", unit: kG, low: 0.567, high: 0.8506, atol: 0.00028, rtol: 0.0, max_travel: 0.0709}
  - {name: "QUAD:LI21:161:BCTRL", unit: kG, low: -1.1693, high: -0.7795, atol: 0.00039, rtol: 0.0, max_travel: 0.0975}
  - {name: "QUAD:LI21:211:BCTRL", unit: kG, low: 1.4668, high: 2.2002, atol: 0.00073, rtol: 0.0, max_travel: 0.1834}
  - {name: "QUAD:LI21:271:BCTRL", unit: kG, low: 1.2372, high: 1.8558, atol: 0.00062, rtol: 0.0, max_travel: 0.1546}
  - {name: "QUAD:LI21:278:BCTRL", unit: kG, low: -2.0014, high: -1.3342, atol: 0.00067, rtol: 0.0, max_travel: 0.1668}
  - {name: "QUAD:LI21:315:BCTRL", unit: kG, low: 1.5931, high: 2.3897, atol: 0.0008, rtol: 0.0, max_travel: 0.1991}
  - {name: "QUAD:LI21:335:BCTRL", unit: kG, low: -1.8385, high: -1.2257, atol: 0.00061, rtol: 0.0, max_travel: 0.1532}
  - {name: "QUAD:LI21:357:BCTRL", unit: kG, low: 0.9774, high: 1.4662, atol: 0.00049, rtol: 0.0, max_travel: 0.1222}
  - {name: "QUAD:LI21:401:BCTRL", unit: kG, low: -0.6031, high: -0.4021, atol: 0.0002, rtol: 0.0, max_travel: 0.0502}
  - {name: "QUAD:LI21:501:BCTRL", unit: kG, low: 0.6433, high: 0.9649, atol: 0.00032, rtol: 0.0, max_travel: 0.0804}
  - {name: "QUAD:LI21:601:BCTRL", unit: kG, low: -1.3267, high: -0.8845, atol: 0.00044, rtol: 0.0, max_travel: 0.1106}
  - {name: "QUAD:LI21:701:BCTRL", unit: kG, low: 1.1258, high: 1.6886, atol: 0.00056, rtol: 0.0, max_travel: 0.1407}
  - {name: "QUAD:LI21:801:BCTRL", unit: kG, low: -2.0504, high: -1.367, atol: 0.00068, rtol: 0.0, max_travel: 0.1708}
  - {name: "QUAD:LI21:901:BCTRL", unit: kG, low: 1.6082, high: 2.4122, atol: 0.0008, rtol: 0.0, max_travel: 0.201}
  - {name: "QUAD:LI22:201:BCTRL", unit: kG, low: -2.7742, high: -1.8494, atol: 0.00092, rtol: 0.0, max_travel: 0.2312}
  - {name: "QUAD:LI22:301:BCTRL", unit: kG, low: 2.0906, high: 3.136, atol: 0.001, rtol: 0.0, max_travel: 0.2614}
  - {name: "QUAD:LI22:401:BCTRL", unit: kG, low: -3.4978, high: -2.3318, atol: 0.0012, rtol: 0.0, max_travel: 0.2915}
  - {name: "QUAD:LI22:501:BCTRL", unit: kG, low: 2.5731, high: 3.8597, atol: 0.0013, rtol: 0.0, max_travel: 0.3216}
  - {name: "QUAD:LI22:601:BCTRL", unit: kG, low: -4.2215, high: -2.8143, atol: 0.0014, rtol: 0.0, max_travel: 0.3518}
  - {name: "QUAD:LI22:701:BCTRL", unit: kG, low: 3.0555, high: 4.5833, atol: 0.0015, rtol: 0.0, max_travel: 0.382}
  - {name: "QUAD:LI22:801:BCTRL", unit: kG, low: -4.9452, high: -3.2968, atol: 0.0016, rtol: 0.0, max_travel: 0.4121}
  - {name: "QUAD:LI22:901:BCTRL", unit: kG, low: 3.538, high: 5.307, atol: 0.0018, rtol: 0.0, max_travel: 0.4423}
  - {name: "QUAD:LI23:201:BCTRL", unit: kG, low: -5.6688, high: -3.7792, atol: 0.0019, rtol: 0.0, max_travel: 0.4724}
  - {name: "QUAD:LI23:301:BCTRL", unit: kG, low: 4.0205, high: 6.0307, atol: 0.002, rtol: 0.0, max_travel: 0.5026}
  - {name: "QUAD:LI23:401:BCTRL", unit: kG, low: -6.3925, high: -4.2617, atol: 0.0021, rtol: 0.0, max_travel: 0.5327}
  - {name: "QUAD:LI23:501:BCTRL", unit: kG, low: 4.5029, high: 6.7543, atol: 0.0023, rtol: 0.0, max_travel: 0.5628}
  - {name: "QUAD:LI23:601:BCTRL", unit: kG, low: -7.1162, high: -4.7442, atol: 0.0024, rtol: 0.0, max_travel: 0.593}
  - {name: "QUAD:LI23:701:BCTRL", unit: kG, low: 4.9854, high: 7.478, atol: 0.0025, rtol: 0.0, max_travel: 0.6231}
  - {name: "QUAD:LI23:801:BCTRL", unit: kG, low: -7.8398, high: -5.2266, atol: 0.0026, rtol: 0.0, max_travel: 0.6533}
  - {name: "QUAD:LI23:901:BCTRL", unit: kG, low: 5.4678, high: 8.2018, atol: 0.0027, rtol: 0.0, max_travel: 0.6835}
  - {name: "QUAD:LI24:201:BCTRL", unit: kG, low: -8.5636, high: -5.709, atol: 0.0029, rtol: 0.0, max_travel: 0.7136}
  - {name: "QUAD:LI24:301:BCTRL", unit: kG, low: 5.9502, high: 8.9254, atol: 0.003, rtol: 0.0, max_travel: 0.7438}
  - {name: "QUAD:LI24:401:BCTRL", unit: kG, low: -9.2873, high: -6.1915, atol: 0.0031, rtol: 0.0, max_travel: 0.774}
  - {name: "QUAD:LI24:501:BCTRL", unit: kG, low: 6.4327, high: 9.6491, atol: 0.0032, rtol: 0.0, max_travel: 0.8041}
  - {name: "QUAD:LI24:601:BCTRL", unit: kG, low: -10.0109, high: -6.6739, atol: 0.0033, rtol: 0.0, max_travel: 0.8342}
  - {name: "QUAD:LI24:701:BCTRL", unit: kG, low: 4.256, high: 6.384, atol: 0.0021, rtol: 0.0, max_travel: 0.532}
  - {name: "QUAD:LI24:901:BCTRL", unit: kG, low: -9.737, high: -6.4914, atol: 0.0032, rtol: 0.0, max_travel: 0.8114}
  - {name: "QUAD:LI25:201:BCTRL", unit: kG, low: 7.6458, high: 11.4688, atol: 0.0038, rtol: 0.0, max_travel: 0.9557}
  - {name: "QUAD:LI25:401:BCTRL", unit: kG, low: -5.6704, high: -3.7802, atol: 0.0019, rtol: 0.0, max_travel: 0.4726}
  - {name: "QUAD:LI25:601:BCTRL", unit: kG, low: 4.1458, high: 6.2188, atol: 0.0021, rtol: 0.0, max_travel: 0.5182}
  - {name: "QUAD:LI25:801:BCTRL", unit: kG, low: -6.1264, high: -4.0842, atol: 0.002, rtol: 0.0, max_travel: 0.5106}
  - {name: "QUAD:LI26:201:BCTRL", unit: kG, low: 8.6713, high: 13.0069, atol: 0.0043, rtol: 0.0, max_travel: 1.0839}
  - {name: "QUAD:LI26:301:BCTRL", unit: kG, low: -14.2248, high: -9.4832, atol: 0.0047, rtol: 0.0, max_travel: 1.1854}
  - {name: "QUAD:LI26:401:BCTRL", unit: kG, low: 10.0926, high: 15.139, atol: 0.005, rtol: 0.0, max_travel: 1.2616}
  - {name: "QUAD:LI26:501:BCTRL", unit: kG, low: -14.1258, high: -9.4172, atol: 0.0047, rtol: 0.0, max_travel: 1.1772}
  - {name: "QUAD:LI26:601:BCTRL", unit: kG, low: 11.9812, high: 17.9718, atol: 0.006, rtol: 0.0, max_travel: 1.4977}
  - {name: "QUAD:LI26:701:BCTRL", unit: kG, low: -16.3247, high: -10.8831, atol: 0.0054, rtol: 0.0, max_travel: 1.3604}
  - {name: "QUAD:LI26:801:BCTRL", unit: kG, low: 10.663, high: 15.9944, atol: 0.0053, rtol: 0.0, max_travel: 1.3329}
  - {name: "QUAD:LI26:901:BCTRL", unit: kG, low: -15.8683, high: -10.5789, atol: 0.0053, rtol: 0.0, max_travel: 1.3223}
  - {name: "QUAD:LI27:201:BCTRL", unit: kG, low: 5.961, high: 8.9414, atol: 0.003, rtol: 0.0, max_travel: 0.7451}
  - {name: "QUAD:LI27:401:BCTRL", unit: kG, low: -9.4109, high: -6.2739, atol: 0.0031, rtol: 0.0, max_travel: 0.7842}
  - {name: "QUAD:LI27:601:BCTRL", unit: kG, low: 6.5869, high: 9.8803, atol: 0.0033, rtol: 0.0, max_travel: 0.8234}
  - {name: "QUAD:LI27:801:BCTRL", unit: kG, low: -10.3496, high: -6.8998, atol: 0.0034, rtol: 0.0, max_travel: 0.8625}
  - {name: "QUAD:LI28:201:BCTRL", unit: kG, low: 7.2127, high: 10.8191, atol: 0.0036, rtol: 0.0, max_travel: 0.9016}
  - {name: "QUAD:LI28:401:BCTRL", unit: kG, low: -11.2884, high: -7.5256, atol: 0.0038, rtol: 0.0, max_travel: 0.9407}
  - {name: "QUAD:LI28:601:BCTRL", unit: kG, low: 7.8386, high: 11.7578, atol: 0.0039, rtol: 0.0, max_travel: 0.9798}
  - {name: "QUAD:LI28:801:BCTRL", unit: kG, low: -12.2272, high: -8.1514, atol: 0.0041, rtol: 0.0, max_travel: 1.0189}
  - {name: "QUAD:LI29:201:BCTRL", unit: kG, low: 8.4644, high: 12.6966, atol: 0.0042, rtol: 0.0, max_travel: 1.0581}
  - {name: "QUAD:LI29:401:BCTRL", unit: kG, low: -13.166, high: -8.7774, atol: 0.0044, rtol: 0.0, max_travel: 1.0972}
  - {name: "QUAD:LI29:601:BCTRL", unit: kG, low: 9.0902, high: 13.6354, atol: 0.0045, rtol: 0.0, max_travel: 1.1363}
  - {name: "QUAD:LI29:801:BCTRL", unit: kG, low: -14.1048, high: -9.4032, atol: 0.0047, rtol: 0.0, max_travel: 1.1754}
  - {name: "QUAD:LI30:201:BCTRL", unit: kG, low: 9.7161, high: 14.5741, atol: 0.0049, rtol: 0.0, max_travel: 1.2145}
  - {name: "QUAD:LI30:401:BCTRL", unit: kG, low: -15.0436, high: -10.029, atol: 0.005, rtol: 0.0, max_travel: 1.2536}
  - {name: "QUAD:LI30:601:BCTRL", unit: kG, low: 10.3419, high: 15.5129, atol: 0.0052, rtol: 0.0, max_travel: 1.2927}
  - {name: "QUAD:LI30:801:BCTRL", unit: kG, low: -15.9823, high: -10.6549, atol: 0.0053, rtol: 0.0, max_travel: 1.3319}
  - {name: "QUAD:LTUH:620:BCTRL", unit: kG, low: 23.0154, high: 34.5232, atol: 0.012, rtol: 0.0, max_travel: 2.877}
  - {name: "QUAD:LTUH:640:BCTRL", unit: kG, low: -77.2069, high: -51.4713, atol: 0.026, rtol: 0.0, max_travel: 6.4339}
  - {name: "QUAD:LTUH:660:BCTRL", unit: kG, low: 39.82, high: 59.73, atol: 0.02, rtol: 0.0, max_travel: 4.9775}
  - {name: "QUAD:LTUH:680:BCTRL", unit: kG, low: -90.2456, high: -60.1638, atol: 0.03, rtol: 0.0, max_travel: 7.5204}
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
