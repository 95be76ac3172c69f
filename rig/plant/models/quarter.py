"""`quarter`: one corner, the quarter car of eq. 4.33 (Table 4.5), on one servo post.

Reported on corner FL; the other corners' signals are 0. The damper is the Bingham MR damper
of the settings (eq. 4.32); its viscous cs is part of the linear model (rig.plant.linear).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rig.plant.linear import build_car, make_corner_car
from rig.plant.models.base import PlantModel, car_noise_kinds, car_sample_frames
from rig.plant.params import GRAVITY
from rig.plant.settings import PlantSettings


class QuarterModel(PlantModel):
    name = "quarter"
    corners = (0,)

    def __init__(self, settings: PlantSettings):
        q = settings.quarter_params()
        posts = settings.section("posts")
        wn = 2.0 * math.pi * posts["bandwidth_hz"]
        self.mats = build_car(
            Mb=[[q.m2]], P=[[1.0]], m1=[q.m1], ks=[q.ks], cs=[settings.damper.cs], kt=[q.kt],
            static_load=[(q.m1 + q.m2) * GRAVITY], wn=wn, zeta=posts["damping"],
        )
        self.car = make_corner_car(self.mats, settings.dt, settings.substeps, v_max=posts["velocity_limit_mps"],
                             end_stop=posts["end_stop_m"], liftoff=settings.section("quarter")["tyre_liftoff"])
        self.sample_frames = car_sample_frames()
        self.noise_kinds = car_noise_kinds()
        # where `measure` puts the outputs [x0, d, wheel accel, tyre load, body accel]
        self._corner_signals = [k * len(sigs) for k, (_, sigs) in enumerate(self.sample_frames)]

    def step(self, setpoints: Sequence[float], fmr_start: Sequence[float], fmr_end: Sequence[float]) -> None:
        self.car.step(setpoints, fmr_start, fmr_end)

    def measure(self, currents: Sequence[float]) -> list[float]:
        x0, d, wa, tl, ba = self.car.outputs()
        z = 0.0
        return [x0, z, z, z, d, z, z, z, wa, z, z, z, tl, z, z, z, ba, z, z, z]

    def measure_live(self, currents: Sequence[float], live: Sequence[int]) -> list[float]:
        if live == self._corner_signals:  # the one corner of each car frame: the outputs as they are
            return self.car.outputs()
        return super().measure_live(currents, live)

    def post_state(self) -> tuple[list[float], list[float]]:
        return self.car.post_state()

    def reset(self) -> None:
        self.car.reset()

    def body_state(self) -> np.ndarray:
        """[x2, x1, x2', x1', x0, x0'] (m, m/s) for tests and studies."""
        return self.car.state
