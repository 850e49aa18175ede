"""Tests of twin.powertrain."""
