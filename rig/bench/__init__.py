"""Bench identification: the damper lag and Bingham tests."""
