"""The twin in step with a running test: the online twin, its worker thread and child process, the
start of a rocking test.

May import: twin.analysis, daq (decoded samples, the trigger), and every layer below
twin.analysis.
"""
