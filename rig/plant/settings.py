"""Plant configuration: the TOML schema, its defaults and the typed objects built from it.

Every key is optional; a file only names what differs from the defaults. Errors are one line
naming the key (``config damper.cs: expected a number > 0, got 'abc'``). `README.md`, section
"## Plant", lists the keys (generated from `SCHEMA` by `schema_doc`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from controllers.params import (
    DAMPER_PRESETS,
    DEFAULT_DAMPER,
    BinghamParams,
    FullCarParams,
    LagParams,
    QuarterCarParams,
    current_name,
)
from rig.config import Field, boolean, choice, integer, load_toml, number, schema_doc, text, validate
from rig.errors import ConfigError

MODEL_REGISTRY: dict[str, str] = {
    "quarter": "rig.plant.models.quarter:QuarterModel",
    "full": "rig.plant.models.full:FullModel",
    "bench": "rig.plant.models.bench:BenchModel",
}
"""Plant model name -> ``module:class`` (rig.plant.models.make_model builds it). Registering a
model is one line here; the config check and `--model`'s choices follow."""
MODELS = tuple(MODEL_REGISTRY)
_LAG = LagParams()
_Q = QuarterCarParams()
_F = FullCarParams()
_PRESET = choice(tuple(DAMPER_PRESETS))


def _damper_preset(value: Any) -> str:
    """A damper preset name; the deprecated 'seed' is taken as 'chapter' (a warning on stderr)."""
    return _PRESET(current_name(value) if isinstance(value, str) else value)

SCHEMA: dict[str, Any] = {
    "plant": {
        "model": Field(choice(MODELS), "quarter", "plant model (the --model option wins)"),
        "sample_rate_hz": Field(number(ge=10, le=5000), 500.0, "DAQ sample rate [Hz] (--rate wins)"),
        "substeps": Field(integer(ge=1, le=100), 4, "integration substeps per sample"),
        "seed": Field(integer(ge=0), 0, "sensor-noise RNG seed (--seed wins)"),
        "lockstep_timeout_s": Field(number(gt=0, le=60), 0.5,
                                    "lockstep: wall time to wait for the command of a sample before advancing anyway [s]"),
        "lockstep_early_step": Field(boolean(), True,
                                     "lockstep: step on the tick's drive command when the damper command cannot act within the step (same results)"),
        "realtime_spin_s": Field(number(ge=0, le=0.01), 0.0001,
                                 "realtime: busy-poll this long before each tick for low jitter [s]"),
    },
    "damper": {
        "preset": Field(_damper_preset, DEFAULT_DAMPER, "Bingham preset (controllers.params.DAMPER_PRESETS)"),
        "file": Field(text(), None, "a `rig identify-damper` result (damper.json, relative to this config): its "
                                    "cs, a1, a2, a3 and current range replace the preset's"),
        "cs": Field(number(ge=0), None, "viscous coefficient [N s/m] (overrides the preset)"),
        "a1": Field(number(), None, "Bingham a1 [N/A^2] (eq. 4.32)"),
        "a2": Field(number(), None, "Bingham a2 [N/A]"),
        "a3": Field(number(ge=0), None, "Bingham a3 [N]"),
        "i_min": Field(number(ge=0), None, "driver current range, low end [A]"),
        "i_max": Field(number(gt=0, le=4.095), None, "driver current range, high end [A]"),
    },
    "lag": {
        "dead_time_rise": Field(number(ge=0, le=1), _LAG.dead_time_rise, "pure delay, rising current [s]"),
        "time_constant_rise": Field(number(ge=0, le=1), _LAG.time_constant_rise, "first-order time constant, rising [s]"),
        "dead_time_fall": Field(number(ge=0, le=1), _LAG.dead_time_fall, "pure delay, falling current [s]"),
        "time_constant_fall": Field(number(ge=0, le=1), _LAG.time_constant_fall, "first-order time constant, falling [s]"),
    },
    "driver": {
        "watchdog_s": Field(number(gt=0), 0.05, "no valid RIG_DAMPER_CMD for this long -> fail-safe current [s]"),
        "failsafe_current_a": Field(number(ge=0), 0.5, "fail-safe coil current [A] (medium-firm passive setting)"),
    },
    "posts": {
        "bandwidth_hz": Field(number(gt=0, le=500), 40.0, "servo post natural frequency [Hz]"),
        "damping": Field(number(gt=0, le=10), 0.7, "servo post damping ratio"),
        "stroke_m": Field(number(gt=0), 0.1, "setpoint stroke limit +-[m]; beyond it: INTERLOCK SETPOINT_STROKE"),
        "velocity_limit_mps": Field(number(gt=0), 1.5, "post velocity limit +-[m/s] (valve flow)"),
        "end_stop_m": Field(number(gt=0), 0.11, "mechanical end stop +-[m]"),
    },
    "shaker": {
        "drive_timeout_s": Field(number(gt=0), 0.05, "no valid RIG_DRIVE_CMD for this long -> HOLD [s]"),
        "hold_s": Field(number(ge=0), 0.2, "HOLD: time at the last setpoint before ramping to neutral [s]"),
        "ramp_rate_mps": Field(number(gt=0), 0.02, "ramp to neutral (HOLD, INTERLOCK) [m/s]"),
        "feedback_limit_m": Field(number(gt=0), 0.105, "post feedback beyond +-this -> INTERLOCK FEEDBACK_LIMIT [m]"),
    },
    "sensors": {
        "noise": Field(boolean(), True, "add Gaussian sensor noise (then the codec quantises)"),
        "accel_std_mps2": Field(number(ge=0), 0.02, "accelerometer noise std [m/s^2]"),
        "disp_std_m": Field(number(ge=0), 5e-5, "LVDT / post displacement noise std [m]"),
        "load_std_n": Field(number(ge=0), 1.0, "tyre load cell noise std [N]"),
        "force_std_n": Field(number(ge=0), 1.0, "bench load cell noise std [N]"),
        "vel_std_mps": Field(number(ge=0), 1e-4, "bench rod velocity noise std [m/s]"),
        "current_std_a": Field(number(ge=0), 0.001, "driver current measurement noise std [A]"),
    },
    "quarter": {
        "ks": Field(number(gt=0), _Q.ks, "suspension stiffness [N/m] (Table 4.5)"),
        "kt": Field(number(gt=0), _Q.kt, "tyre stiffness [N/m]"),
        "m2": Field(number(gt=0), _Q.m2, "sprung mass [kg]"),
        "m1": Field(number(gt=0), _Q.m1, "unsprung mass [kg]"),
        "tyre_liftoff": Field(boolean(), True, "clamp the total tyre force at 0 (tyre lifts off)"),
    },
    "full": {
        "a": Field(number(gt=0), _F.a, "CG to front axle [m] (Table 4.12)"),
        "b": Field(number(gt=0), _F.b, "CG to rear axle [m]"),
        "t": Field(number(gt=0), _F.t, "half track [m]"),
        "m2": Field(number(gt=0), _F.m2, "sprung mass [kg]"),
        "m1": Field(number(gt=0), _F.m1, "unsprung mass per corner [kg]"),
        "ks_front": Field(number(gt=0), _F.ks_front, "front suspension stiffness [N/m]"),
        "ks_rear": Field(number(gt=0), _F.ks_rear, "rear suspension stiffness [N/m]"),
        "kt": Field(number(gt=0), _F.kt, "tyre stiffness [N/m]"),
        "ip": Field(number(gt=0), _F.i_pitch, "pitch inertia [kg m^2]"),
        "ir": Field(number(gt=0), _F.i_roll, "roll inertia [kg m^2]"),
        "passive_cs_front": Field(number(ge=0), 0.0,
                                  "viscous damper in parallel with the MR damper, front [N s/m] (Table 4.12: 1000)"),
        "passive_cs_rear": Field(number(ge=0), 0.0, "same, rear [N s/m] (Table 4.12: 1100)"),
        "tyre_liftoff": Field(boolean(), True, "clamp the total tyre force at 0 (tyre lifts off)"),
    },
    "bench": {
        "sgn_band_mps": Field(number(gt=0), 1e-4,
                              "sgn(v) of eq. 4.32 is tanh(v / band) on the bench (rod is displacement-driven) [m/s]"),
    },
}


@dataclass(frozen=True)
class PlantSettings:
    """Validated configuration. `raw` is the nested dict of every key (defaults filled in)."""

    raw: dict
    model: str
    sample_rate_hz: float
    substeps: int
    seed: int
    lockstep_timeout_s: float
    damper: BinghamParams
    lag: LagParams
    source: str = "defaults"

    @property
    def dt(self) -> float:
        return 1.0 / self.sample_rate_hz

    def section(self, name: str) -> dict:
        return self.raw[name]

    def quarter_params(self) -> QuarterCarParams:
        q = self.raw["quarter"]
        return QuarterCarParams(ks=q["ks"], kt=q["kt"], m2=q["m2"], m1=q["m1"])

    def full_params(self) -> FullCarParams:
        f = self.raw["full"]
        values = {k: f[k] for k in ("a", "b", "t", "m2", "m1", "ks_front", "ks_rear", "kt")}
        return replace(_F, i_pitch=f["ip"], i_roll=f["ir"], **values)


def build_settings(data: dict | None = None, *, source: str = "defaults", model: str | None = None,
                   rate: float | None = None, seed: int | None = None) -> PlantSettings:
    """Validate `data` (a TOML dict) against SCHEMA and apply command-line overrides."""
    raw = validate(data or {}, SCHEMA, prefix="config")
    p = raw["plant"]
    if model is not None:
        if model not in MODELS:
            raise ConfigError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")
        p["model"] = model
    if rate is not None:
        p["sample_rate_hz"] = validate({"plant": {"sample_rate_hz": rate}}, {"plant": {"sample_rate_hz": SCHEMA["plant"]["sample_rate_hz"]}},
                                       prefix="--rate")["plant"]["sample_rate_hz"]
    if seed is not None:
        if seed < 0:
            raise ConfigError(f"--seed: expected an integer >= 0, got {seed}")
        p["seed"] = int(seed)
    d = raw["damper"]
    base = DAMPER_PRESETS[d["preset"]]
    if d["file"] is not None:
        from rig.bench.identify import load_damper_result
        from rig.errors import RigError

        path = Path(d["file"])
        if not path.is_absolute() and source != "defaults":
            path = Path(source).parent / path
        try:
            base = load_damper_result(path)
        except RigError as exc:
            raise ConfigError(f"config damper.file: {exc}") from None
    over = {k: d[k] for k in ("cs", "a1", "a2", "a3", "i_min", "i_max") if d[k] is not None}
    try:
        damper = replace(base, **over)
    except ValueError as exc:  # BinghamParams validation (controllers engineer's checks)
        raise ConfigError(f"config damper: {exc}") from None
    if not damper.i_min < damper.i_max:
        raise ConfigError(f"config damper.i_max: expected a number > damper.i_min ({damper.i_min:g}), got {damper.i_max:g}")
    lag_cfg = raw["lag"]
    lag = LagParams(**lag_cfg)
    fs = raw["driver"]["failsafe_current_a"]
    if not damper.i_min <= fs <= damper.i_max:
        raise ConfigError(
            f"config driver.failsafe_current_a: expected a number in [{damper.i_min:g}, {damper.i_max:g}] A, got {fs:g}")
    posts = raw["posts"]
    if posts["end_stop_m"] < posts["stroke_m"]:
        raise ConfigError(f"config posts.end_stop_m: expected a number >= posts.stroke_m ({posts['stroke_m']:g}), "
                          f"got {posts['end_stop_m']:g}")
    if posts["stroke_m"] > 0.2045:
        raise ConfigError(f"config posts.stroke_m: expected a number <= 0.2045 (DBC setpoint range), got {posts['stroke_m']:g}")
    return PlantSettings(raw=raw, model=p["model"], sample_rate_hz=p["sample_rate_hz"], substeps=p["substeps"],
                         seed=p["seed"], lockstep_timeout_s=p["lockstep_timeout_s"], damper=damper, lag=lag,
                         source=source)


def load_settings(path: str | Path | None = None, **overrides) -> PlantSettings:
    """Read a TOML file (or none: defaults) and build the settings; overrides as in build_settings."""
    if path is None:
        return build_settings(None, **overrides)
    return build_settings(load_toml(path), source=str(path), **overrides)


def keys_doc() -> list[str]:
    """`table.key = default  # meaning` for every key (README "## Plant")."""
    return schema_doc(SCHEMA)
