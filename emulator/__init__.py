"""The rig emulator: a perturbed plant (the twin's rig model with hidden parameters), the sensor
chain and fault injection, put on any python-can bus in real time.

May import: daq, twin.experiments, twin.solvers, twin.powertrain, twin.model; nothing imports
emulator but the CLI and tests.
"""
