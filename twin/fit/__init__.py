"""Fits of model parameters to the paper's modal results (rig, detailed and reduced powertrain); run
as scripts with --write.

May import: twin.experiments, twin.solvers, twin.powertrain, twin.model.
"""
