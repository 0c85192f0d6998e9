"""The simulated machine: a caproto soft-IOC backed by Heron's machine models.

``heron sim-ioc --machine injector|amis`` (or ``python -m ioc_sim``) serves, on the port in
``EPICS_CA_SERVER_PORT``, with every name after ``--prefix``:

- per tunable model input, its setpoint (``ao`` record, RW, ``.DRVL/.DRVH/.LOPR/.HOPR`` = the model's
  range, a put outside it is refused) and its readback (RO), which slews toward the setpoint at
  ``--slew`` ranges per second with ``--readback-noise``; SLAC names (``service.naming``):
  ``…:BCTRL`` → ``…:BACT`` and the trim status ``…:STATCTRLSUB.T`` (non-zero while it moves),
  ``…_PDES``/``…_ADES`` → ``…_S_PV``/``…_S_AV``, any other name → ``…_RBV``;
- fixed inputs (the LCLS RF amplitudes) as the same pair, setpoint read-only; inputs the machine only
  measures (the LCLS laser and charge) as one RO PV (``--tune-measured``: as a pair, e.g. for the 13-D problem);
- every model output (RO), computed from the model at the readbacks each scan (``--scan-rate``) with
  relative noise ``--noise``, its own alarm: MINOR outside the model's range, INVALID where the
  model gives NaN;
- ``SIM:<MACHINE>:`` controls: ``RESET``, ``FAULT:INVALID|NAN|BEAM_LOSS`` (Off/On),
  ``FAULT:STUCK`` (a setpoint name; '' frees), ``FAULT:HANG`` (s), ``NOISE:OUTPUT``,
  ``NOISE:READBACK``, ``SLEW``, ``TICK`` and ``DRIFT:ELAPSED`` (RO); AMIS also ``SPECIES`` (14N/16O).

Python: ``service.machine.sim.SimMachine`` is the same machine in-process (``.faults``, ``.stick``,
``.reset``); ``ioc_sim.control.SimControl`` drives a running IOC's controls over CA;
``models.mismatch`` makes the sim-to-machine mismatch of any MachineModel.
"""
