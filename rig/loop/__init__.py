"""The closed loop: the pure core (assembler, safety and modes, control), the real-time shell, replay, a run."""

LAW_NAMES = {"passive": "passive", "skyhook": "skyhook", "II": "controller_ii",
             "I": "controller_i", "lqg": "lqg", "smc": "smc"}
"""CLI controller name (`rig run --controller`) -> controllers.laws registry name. Here, not in
rig.loop.control, so that the CLI checks the name before the controllers are imported."""
