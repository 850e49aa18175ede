"""The twin in step with a running test: the online twin (online; its records and linear maps in
records and maps), its worker thread (worker) and child process (process), the start of a rocking
test (rocking), the dashboard feed and lag account of ``rigtwin live`` (feed; the dashboard itself
is handed in from twin.views).

May import: twin.analysis, daq (decoded samples, the trigger), and every layer below
twin.analysis.
"""
