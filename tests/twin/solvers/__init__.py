"""Tests of twin.solvers."""
