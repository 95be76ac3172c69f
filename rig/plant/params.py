"""Parameter sets the plant needs beyond `controllers.params` (data only).

`FullCarParams` is the 7-DOF car of seed 4.6.1 (eq. 4.54-4.60), Table 4.12. Used from
`controllers.params.FullCarParams` instead when that exists (same field names).
"""
from __future__ import annotations

from dataclasses import dataclass

GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class FullCarParams:
    """Table 4.12. a, b: CG to front/rear axle [m]; t: half track [m]; m2 sprung mass [kg];
    m1 unsprung mass per corner [kg]; ks_front/ks_rear suspension stiffness [N/m];
    kt tyre stiffness [N/m]; ip pitch, ir roll moment of inertia [kg m^2];
    cs_front/cs_rear the passive dampers of Table 4.12 [N s/m] (the plant replaces them by
    the MR dampers unless told to keep a parallel viscous part, see rig.plant.models.full).
    """

    a: float = 1.4
    b: float = 1.7
    t: float = 0.45
    m2: float = 1500.0
    m1: float = 59.0
    cs_front: float = 1000.0
    cs_rear: float = 1100.0
    ks_front: float = 35_000.0
    ks_rear: float = 38_000.0
    ip: float = 2160.0
    ir: float = 460.0
    kt: float = 190_000.0


def full_car_defaults() -> FullCarParams:
    """Table 4.12, from controllers.params if the controllers part provides it."""
    try:
        from controllers.params import FullCarParams as Shared  # type: ignore[attr-defined]
    except ImportError:
        return FullCarParams()
    shared = Shared()
    alias = {"ip": "i_pitch", "ir": "i_roll"}  # controllers.params names
    values = {}
    for k in FullCarParams.__dataclass_fields__:
        v = getattr(shared, k, getattr(shared, alias.get(k, k), None))
        if v is None:  # unknown layout: keep ours (the same Table 4.12 values)
            return FullCarParams()
        values[k] = float(v)
    return FullCarParams(**values)
