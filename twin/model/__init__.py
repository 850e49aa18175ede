"""The model core: the System contract, torsional elements, modal analysis, parameter files and
their validator, the rig model and the model registry (data: params/*.toml).

May import: twin.errors only (the registry in rig loads the powertrain models by name, lazily:
the known exception left, see docs/layout-plan.md).
"""
