"""Identification of rig parameters from recorded tests (``rigtwin identify``): :mod:`.fit`
runs the least-squares fit, :mod:`.params` names the free parameters and writes the file."""
