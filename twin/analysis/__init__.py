"""Measured against simulated: a recording as arrays, the gauge calibration, the metrics, running a
recording against the twin (replay) and the TestRun record the views draw.

May import: daq (reading recordings), twin.fit, twin.experiments, twin.solvers, twin.powertrain,
twin.model (replay's use of twin.live.rocking.motion_onset is the known exception left, see
docs/layout-plan.md).
"""
