# The LCLS injector's sim-to-machine mismatch, mild regime: the nominal surrogate stays well correlated
# with the machine it meets (r = 0.91 on random points, 0.93 in the runs of `heron bench sim-to-machine`).
# Serve it with: heron sim-ioc --machine injector --mismatch lcls_mild
input_offset:
  SOLN:IN20:121:BCTRL: 0.004
  QUAD:IN20:361:BCTRL: 0.25
input_scale:
  QUAD:IN20:425:BCTRL: 1.08
  QUAD:IN20:511:BCTRL: 0.93
output_scale:
  OTRS:IN20:571:XRMS: 1.15
  OTRS:IN20:571:YRMS: 0.9
