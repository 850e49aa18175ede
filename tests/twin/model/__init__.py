"""Tests of twin.model."""
