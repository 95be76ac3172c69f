"""Rig side: everything that touches the world (bus, codec, loop, plant, profiles, logs, reports, CLI)."""
from pathlib import Path

DBC_PATH = Path(__file__).resolve().parent.parent / "dbc" / "rig.dbc"
CORNERS = ("FL", "FR", "RL", "RR")
