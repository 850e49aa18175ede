"""Tests of twin.fit."""
