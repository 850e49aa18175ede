"""Tests of twin.views."""
