"""`bench`: one MR damper on a displacement-controlled damper tester with a load cell.

The rod follows the drive setpoint POST_SETPOINT_FL through the same servo post model as the
rig's posts (second order, velocity limit, end stops). The load cell reads the damper force
of eq. 4.32, F = cs v + F_MR(I) sgn(v), with v the rod velocity and I the coil current now.
The rod is displacement-driven (no mass to integrate through), so sgn(v) is smoothed to
tanh(v / band) with a narrow band (`[bench] sgn_band_mps`, default 0.1 mm/s: F_MR is within
1e-6 of its full value above 0.8 mm/s). Sample frame: BENCH_FORCE (FORCE, ROD_DISP, ROD_VEL).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rig.plant.linear import discretise
from rig.plant.models.base import PlantModel
from rig.plant.settings import PlantSettings


class BenchModel(PlantModel):
    name = "bench"
    corners = (0,)
    sample_frames = (("BENCH_FORCE", ("FORCE", "ROD_DISP", "ROD_VEL")),)
    noise_kinds = ("force", "disp", "vel")

    def __init__(self, settings: PlantSettings):
        posts = settings.section("posts")
        wn = 2.0 * math.pi * posts["bandwidth_hz"]
        zeta = posts["damping"]
        A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
        B = np.array([[0.0], [wn * wn]])
        Phi, Gam = discretise(A, B, settings.dt)
        (self.p00, self.p01), (self.p10, self.p11) = Phi.tolist()
        self.g0, self.g1 = Gam[:, 0].tolist()
        self.v_max = posts["velocity_limit_mps"]
        self.end_stop = posts["end_stop_m"]
        self.band = settings.section("bench")["sgn_band_mps"]
        self.damper = settings.damper
        self.x = 0.0
        self.v = 0.0

    def step(self, setpoints: Sequence[float], fmr_start: Sequence[float], fmr_end: Sequence[float]) -> None:
        s = setpoints[0]
        x, v = self.x, self.v
        x, v = self.p00 * x + self.p01 * v + self.g0 * s, self.p10 * x + self.p11 * v + self.g1 * s
        v = max(-self.v_max, min(self.v_max, v))
        if x > self.end_stop:
            x, v = self.end_stop, min(v, 0.0)
        elif x < -self.end_stop:
            x, v = -self.end_stop, max(v, 0.0)
        self.x, self.v = x, v

    def force(self, current: float) -> float:
        """Damper force [N] at the rod velocity now and coil current `current` [A] (eq. 4.32)."""
        d = self.damper
        v = self.v
        return d.cs * v + d.coulomb_force(current) * math.tanh(v / self.band)

    def measure(self, currents: Sequence[float]) -> list[float]:
        return [self.force(currents[0]), self.x, self.v]

    def post_state(self) -> tuple[list[float], list[float]]:
        return [self.x], [self.v]

    def reset(self) -> None:
        self.x = self.v = 0.0
