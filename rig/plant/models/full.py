"""`full`: the 7-DOF car of eq. 4.54-4.60 (Table 4.12) on 4 posts.

Body DOFs qb = [x2, theta, phi] (heave [m], pitch [rad], roll [rad]); corner i's body point
z_i = x2 + alpha_i theta + beta_i phi with alpha = -a (front, A/B = FL/FR), +b (rear, C/D =
RL/RR) and beta = +t (left, FL/RL), -t (right). This is the sign convention of eq. 4.55-4.56:
pitch moment b (F_C + F_D) - a (F_A + F_B), roll moment t (F_A - F_B) + t (F_C - F_D).

The chapter's f_A..f_D are active forces. Here each corner has an MR damper instead: viscous cs
from the damper settings plus the Bingham Coulomb force (eq. 4.32). Table 4.12's passive
dampers are replaced by the MR dampers; `[full] passive_cs_front/rear` adds a parallel
viscous part (default 0). Static tyre loads split the sprung weight by the axle distances.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

from controllers.params import FullCarParams
from rig.plant.linear import build_car, make_corner_car
from rig.plant.models.base import PlantModel, car_noise_kinds, car_sample_frames
from rig.plant.params import GRAVITY
from rig.plant.settings import PlantSettings


def corner_geometry(p: FullCarParams) -> list[list[float]]:
    """P (4 x 3): body point heave of each corner from [x2, theta, phi]."""
    return [
        [1.0, -p.a, +p.t],  # FL (A)
        [1.0, -p.a, -p.t],  # FR (B)
        [1.0, +p.b, +p.t],  # RL (C)
        [1.0, +p.b, -p.t],  # RR (D)
    ]


def static_tyre_loads(p: FullCarParams) -> list[float]:
    """Static tyre load per corner [N]: sprung weight split by axle distance, plus the wheel."""
    front = 0.5 * p.m2 * GRAVITY * p.b / (p.a + p.b) + p.m1 * GRAVITY
    rear = 0.5 * p.m2 * GRAVITY * p.a / (p.a + p.b) + p.m1 * GRAVITY
    return [front, front, rear, rear]


class FullModel(PlantModel):
    name = "full"
    corners = (0, 1, 2, 3)

    def __init__(self, settings: PlantSettings):
        p = settings.full_params()
        extra = settings.section("full")
        posts = settings.section("posts")
        cs = settings.damper.cs
        cs_corner = [cs + extra["passive_cs_front"]] * 2 + [cs + extra["passive_cs_rear"]] * 2
        self.params = p
        self.mats = build_car(
            Mb=[[p.m2, 0.0, 0.0], [0.0, p.i_pitch, 0.0], [0.0, 0.0, p.i_roll]],
            P=corner_geometry(p), m1=[p.m1] * 4, ks=[p.ks_front] * 2 + [p.ks_rear] * 2, cs=cs_corner,
            kt=[p.kt] * 4, static_load=static_tyre_loads(p), wn=2.0 * math.pi * posts["bandwidth_hz"],
            zeta=posts["damping"],
        )
        self.car = make_corner_car(self.mats, settings.dt, settings.substeps, v_max=posts["velocity_limit_mps"],
                             end_stop=posts["end_stop_m"], liftoff=extra["tyre_liftoff"])
        self.sample_frames = car_sample_frames()
        self.noise_kinds = car_noise_kinds()

    def step(self, setpoints: Sequence[float], fmr_start: Sequence[float], fmr_end: Sequence[float]) -> None:
        self.car.step(setpoints, fmr_start, fmr_end)

    def measure(self, currents: Sequence[float]) -> list[float]:
        return self.car.outputs()

    def post_state(self) -> tuple[list[float], list[float]]:
        return self.car.post_state()

    def reset(self) -> None:
        self.car.reset()
