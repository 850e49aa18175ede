"""PNG reports (matplotlib, Agg): one sheet per test (sheet, with its panels and modes) and the
driving clunk report (clunk).

May import: as twin.views.
"""
