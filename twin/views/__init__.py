"""Outputs for people: the Rerun dashboard and web viewer, PNG reports (report/).

May import: twin.live, twin.analysis and every layer below; Rerun is imported here only.
"""
