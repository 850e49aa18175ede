"""Time integration of a System: the solve API and its result records, scipy references, and the
exact piecewise-linear solver (exact/).

May import: twin.model.
"""
