"""PNG reports (matplotlib, Agg): one sheet per test (sheet, with its panels and modes) and the
driving clunk report (clunk); the sweep map (sweep_map) and identification report (identify);
save_png (png) writes them.

May import: as twin.views.
"""
