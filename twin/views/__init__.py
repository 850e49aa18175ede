"""Outputs for people: the Rerun dashboard and web viewer, PNG reports (report/), and a replay's
files (replay_files: summary, .rrd, report, MCAP copy with the simulated channels).

May import: twin.live, twin.analysis, daq and every layer below; Rerun is imported here only
(and by ``rigtwin view``'s file check).
"""
