"""Tests of twin.analysis."""
