"""Closed-loop experiment campaigns: runs over drives and RNG seeds, tables, plots."""
