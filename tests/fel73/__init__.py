"""fel73 end to end: its simulated IOC, a daemon run over CA, a campaign (the CI smoke)."""
