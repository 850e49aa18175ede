"""Tests of twin.experiments."""
