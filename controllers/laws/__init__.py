"""Control laws behind one interface (controllers.laws.base.ControlLaw), registered by name.

    law = make_law("controller_i", damper="automotive", tau=0.028)
    law.reset()
    u, current = law.step(Measurement(...), x_hat)       # per sample, per corner

Adding a law means adding a module and a line in LAWS.
"""
from __future__ import annotations

from controllers.laws.base import ACTUATORS, ControlLaw, Measurement
from controllers.laws.lqg import LQGLaw
from controllers.laws.passive import PassiveLaw
from controllers.laws.skyhook import SkyhookLaw, SkyhookOnOffLaw
from controllers.laws.smc import ControllerI, ControllerII, SMCLaw

LAWS: dict[str, type[ControlLaw]] = {
    "passive": PassiveLaw,
    "skyhook_onoff": SkyhookOnOffLaw,
    "skyhook": SkyhookLaw,
    "smc": SMCLaw,
    "controller_i": ControllerI,
    "controller_ii": ControllerII,
    "lqg": LQGLaw,
}
"""Law classes by name. 'controller_i' / 'controller_ii' are the SMC of eq. 4.35-4.38
designed for the lag tau / for tau = 0."""


def make_law(name: str, **options) -> ControlLaw:
    """A new law instance by registry name; ValueError (one line) for an unknown name or
    option, or a bad parameter value."""
    try:
        cls = LAWS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown control law {name!r}; known: {', '.join(LAWS)}") from None
    try:
        return cls(**options)
    except TypeError as exc:
        raise ValueError(f"bad option for law {name!r}: {exc}") from None


__all__ = ["ACTUATORS", "LAWS", "ControlLaw", "Measurement", "make_law"]
