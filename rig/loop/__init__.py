"""The closed loop: the pure core (assembler, safety and modes, control), the real-time shell, replay, a run."""
