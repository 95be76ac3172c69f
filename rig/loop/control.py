"""Per-corner controller the loop core runs: estimator (controllers.estimator) + control law
(controllers.laws) + Bingham inverse, and the loop's belief of the force the damper gives now.

The estimator needs u, the controllable force acting in the sample (eq. 4.34). The loop
knows only the currents it commanded; the coil current follows them through the driver's
dead time and first-order lag (controllers.params.LagParams, Table 4.4), so the belief is
i_b[k] = that lag model run on the commanded currents, and u = F_MR(i_b) sgn(v^) (eq. 4.32)
with v^ the estimator's predicted relative velocity. Deterministic: no clock.

Corner models: ``quarter`` uses Table 4.5; ``full`` uses an equivalent quarter car per
corner of the Table 4.12 car (sprung mass share m2 b/(a+b)/2 front, m2 a/(a+b)/2 rear) for
the laws' gains. On the full plant controllers I and II estimate and predict with the coupled
7-DOF car instead (controllers.vehicle, :class:`FullCarController`: one Kalman filter for the
car, one predictor with all four dampers' command histories); passive, skyhook and lqg keep
a quarter-car estimator per corner.

Two shapes, one interface for rig.loop.core.LoopCore: a list of four per-corner controllers
(``step(meas)`` each), or one whole-car controller (``step_all(meas_list)``, iterable as four
per-corner views for logging and the fingerprint).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from controllers.estimator import SteadyStateEstimator
from controllers.lag import LagLine
from controllers.laws.base import ControlLaw
from controllers.laws.base import Measurement as _Meas
from controllers.models import quarter_car
from controllers.params import BinghamParams, FullCarParams, LagParams, QuarterCarParams, damper_preset
from rig import CORNERS
from rig.loop import LAW_NAMES


def corner_params(plant: str, corner: str) -> QuarterCarParams:
    """Quarter-car parameters the controller assumes for a corner of the plant model."""
    if plant == "quarter":
        return QuarterCarParams()
    if plant == "full":
        p = FullCarParams()  # Table 4.12
        front = corner.startswith("F")
        share = (p.b if front else p.a) / (p.a + p.b) / 2.0
        return QuarterCarParams(ks=p.ks_front if front else p.ks_rear, kt=p.kt, m2=p.m2 * share, m1=p.m1)
    raise ValueError(f"unknown plant model {plant!r} (quarter, full)")


class CurrentBelief(LagLine):
    """The loop's belief of the coil current [A]: commanded currents through the driver's
    dead time + first-order lag (controllers.lag.LagLine: ``push`` a command, ``step`` gives
    the belief now); ``i0`` [A] the current believed at the start."""

    def __init__(self, lag: LagParams, dt: float, i0: float = 0.0):
        super().__init__(lag, dt, i0)


@dataclass
class QuarterCarController:
    """One corner on its quarter-car model: estimator + law + inverse (a rig.loop.core.CornerControl; FullCarController is the whole-car one)."""

    law: ControlLaw
    estimator: SteadyStateEstimator
    damper: BinghamParams
    belief: CurrentBelief

    def _u_belief(self) -> float:
        i = self.belief.step()
        v = self.estimator.state[3]
        f = self.damper.coulomb_force(i)
        return f if v > 0.0 else (-f if v < 0.0 else 0.0)

    def step(self, meas: dict[str, float]) -> tuple[float, float, tuple[float, ...]]:
        """One RUN sample: (current [A], commanded force [N], estimate x[k|k])."""
        u_now = self._u_belief()
        est = self.estimator.step(meas["body_accel"], meas["deflection"], meas["tyre_load"],
                                  meas["post_disp"], u_now)
        m = _Meas(meas["body_accel"], meas["deflection"], meas["post_disp"], meas["tyre_load"])
        u, current = self.law.step(m, est)
        self.belief.push(current)
        return current, u, est

    def passive(self, meas: dict[str, float] | None, current: float) -> tuple[float, ...]:
        """A sample outside RUN (fixed current): keep the estimator and belief true."""
        u_now = self._u_belief()
        if meas is None:
            est = self.estimator.predict_only(u_now)
        else:
            est = self.estimator.step(meas["body_accel"], meas["deflection"], meas["tyre_load"],
                                      meas["post_disp"], u_now)
        self.belief.push(current)
        return est


FULL_CAR_CONTROLLERS = ("I", "II")
"""Controllers that predict and estimate with the coupled full car on the full plant."""


@dataclass
class CornerView:
    """One corner of a whole-car controller, for logging and the fingerprint."""

    law: object
    estimator: object
    damper: BinghamParams
    belief: CurrentBelief


class FullCarController:
    """Controllers I / II on the full plant: controllers.vehicle.FullCarControl behind the
    LoopCore interface (``step_all`` / ``passive_all`` on the four corners' measurement dicts),
    iterable as four :class:`CornerView`."""

    def __init__(self, control) -> None:
        self.control = control
        self.views = [CornerView(law, control.estimator, control.damper, belief)
                      for law, belief in zip(control.laws, control.beliefs)]

    def __iter__(self):
        return iter(self.views)

    def __len__(self) -> int:
        return len(self.views)

    def __getitem__(self, i):
        return self.views[i]

    @staticmethod
    def _rows(meas):
        return [(m["body_accel"], m["deflection"], m["tyre_load"], m["post_disp"]) for m in meas]

    def step_all(self, meas: list[dict[str, float]]):
        """One RUN sample: (currents, commanded forces, corner estimates), FL FR RL RR."""
        return self.control.step(self._rows(meas))

    def passive_all(self, meas: list[dict[str, float]] | None, currents) -> list[tuple[float, ...]]:
        return self.control.passive(None if meas is None else self._rows(meas), currents)


def damper_from_option(damper: str) -> BinghamParams:
    """The damper a controller assumes: a preset name (controllers.params.DAMPER_PRESETS) or
    a `rig identify-damper` result file (damper.json: the identified Bingham parameters and
    the current range they were identified over). ValueError / RigError with one line."""
    if damper.endswith(".json") or "/" in damper or Path(damper).is_file():
        from rig.bench.identify import load_damper_result

        return load_damper_result(damper)
    return damper_preset(damper)


def build_controls(controller: str, plant: str = "quarter", rate: float = 500.0,
                   damper: str = "automotive", lag: LagParams | None = None,
                   law_options: dict | None = None, failsafe_current: float = 0.5):
    """The controller for a CLI controller name (passive, skyhook, II, I, lqg, smc: the
    registry's SMC law, as controller I designed for its own tau option, default 28 ms): four
    CornerControllers, or on the full plant for I and II one FullCarController."""
    from controllers.laws import make_law

    if controller not in LAW_NAMES:
        raise ValueError(f"unknown controller {controller!r}; known: {', '.join(LAW_NAMES)}")
    dt = 1.0 / rate
    bingham = damper_from_option(damper)
    lag = lag or LagParams()
    options = dict(law_options or {})
    if plant == "full" and controller in FULL_CAR_CONTROLLERS and options.get("predictor") != "quarter":
        from controllers.vehicle import FullCarControl

        options.pop("predictor", None)
        laws = [make_law(LAW_NAMES[controller], damper=bingham, dt=dt, params=corner_params(plant, c),
                         predictor="external", **options) for c in CORNERS]
        beliefs = [CurrentBelief(lag, dt, failsafe_current) for _ in CORNERS]
        return FullCarController(FullCarControl(laws, bingham, beliefs, FullCarParams(), dt=dt))
    if options.get("predictor") == "quarter":
        options.pop("predictor")
    law_options = options
    controls = []
    for corner in CORNERS:
        params = corner_params(plant, corner)
        law = make_law(LAW_NAMES[controller], damper=bingham, dt=dt, params=params,
                       **(law_options or {}))
        est = SteadyStateEstimator(quarter_car(params, cs=bingham.cs), dt=dt)
        controls.append(QuarterCarController(law, est, bingham, CurrentBelief(lag, dt, failsafe_current)))
    return controls


def fingerprint(controls: Sequence[QuarterCarController | None]) -> list[dict | None]:
    """Everything the commands of a run depend on besides the frames: law parameters, damper,
    lag belief and estimator gain per corner (logged; the golden replay test compares it)."""
    from dataclasses import asdict

    out: list[dict | None] = []
    for c in controls:
        if c is None:
            out.append(None)
            continue
        out.append({"law": c.law.describe(), "damper": asdict(c.damper), "lag": asdict(c.belief.lag),
                    "estimator_gain": [[float(f"{v:.12g}") for v in row] for row in c.estimator.K]})
    if isinstance(controls, FullCarController):
        rows = [o for o in out if o is not None]  # the full car drives every corner
        out = [{**rows[0], "estimator": "full car (controllers.vehicle)"},
               *({k: v for k, v in o.items() if k != "estimator_gain"} for o in rows[1:])]
    return out
