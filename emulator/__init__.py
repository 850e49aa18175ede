"""The rig emulator: a plant of its own (:mod:`emulator.physics`: its own driveline lumping,
parameters and integrator, not the twin's), the sensor chain and fault injection, put on any
python-can bus in real time, with the hidden truth (:mod:`emulator.truth`) for tests.

May import: daq, twin.experiments (the test plan); nothing imports emulator but the CLI and
tests. The twin's model, parameter files and solvers are off limits (a test checks).
"""
