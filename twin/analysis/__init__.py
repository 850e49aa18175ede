"""Measured against simulated: a recording as arrays, the gauge calibration, the metrics, running a
recording against the twin (replay) and the TestRun record the views draw.

May import: daq (reading recordings), twin.fit, twin.experiments, twin.solvers, twin.powertrain,
twin.model.
"""
