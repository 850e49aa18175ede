"""The exact solver: per-regime linear algebra (regime), the compiled event loop (kernel, numba),
its numpy twin (numpy_loop) and the solver that drives them (solver).

May import: twin.model.
"""
