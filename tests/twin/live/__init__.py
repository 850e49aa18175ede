"""Tests of twin.live."""
