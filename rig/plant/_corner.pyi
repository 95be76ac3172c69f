"""Types of the optional C extension rig/plant/_corner.c (the one-corner car's substeps)."""
from collections.abc import Sequence

class Stepper:
    def __init__(self, M: Sequence[Sequence[float]], gf: Sequence[float], tgf: float, ginv: float,
                 liftoff: bool, static_force: float, kt: float, gap: float,
                 C: Sequence[Sequence[float]]) -> None: ...
    def step(self, x: Sequence[float], s: float, Fa: float, Fb: float, N: int, tc: float,
             l: float) -> tuple[list[float], float, float, float]: ...
    def out(self, x: Sequence[float], s: float, f: float, l: float) -> list[float]: ...
