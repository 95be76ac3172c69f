"""Run logs: MCAP writing and reading, metrics, reports, export, the live view."""
