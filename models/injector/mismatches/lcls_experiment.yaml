# The LCLS injector's sim-to-machine mismatch in the paper's experiment regime: every tuned magnet is
# offset, so the machine's optimum lies elsewhere than the nominal surrogate's, and the OTR2 screen's
# calibration is 10 % low (both sizes read 0.9 of the beam's: one camera, one pixel size). With the three
# fixed initial points of `heron bench sim-to-machine-experiment`, the surrogate's r and MAE against the
# objective measured in a run are near the paper's r = 0.29 ± 0.06, MAE 0.25 ± 0.01 mm; how these
# offsets, the screen's scale and those points were chosen: benchmarks/results/README.md.
# Serve it with: heron sim-ioc --machine injector --mismatch lcls_experiment
input_offset:
  SOLN:IN20:121:BCTRL: 0.003
  QUAD:IN20:361:BCTRL: 0.45
  QUAD:IN20:371:BCTRL: -0.45
  QUAD:IN20:425:BCTRL: 0.45
  QUAD:IN20:441:BCTRL: -0.6
  QUAD:IN20:511:BCTRL: 0.75
  QUAD:IN20:525:BCTRL: -0.75
output_scale:
  OTRS:IN20:571:XRMS: 0.9
  OTRS:IN20:571:YRMS: 0.9
