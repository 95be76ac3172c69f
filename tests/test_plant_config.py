"""TOML config loading and validation: one-line errors naming the key."""
from __future__ import annotations

import subprocess
import sys

import pytest

from controllers.params import DAMPER_PRESETS, LagParams
from rig.config import Field, load_toml, number, validate
from rig.errors import ConfigError
from rig.plant.settings import build_settings, keys_doc, load_settings


def test_defaults():
    s = build_settings()
    assert s.model == "quarter" and s.sample_rate_hz == 500 and s.damper == DAMPER_PRESETS["automotive"]
    assert s.lag == LagParams()  # the defaults are controllers.params data


def test_bench_file_sets_lag_and_bingham(tmp_path):
    f = tmp_path / "bench.toml"
    f.write_text('[plant]\nmodel = "bench"\n[damper]\npreset = "chapter"\na2 = 60.0\n'
                 "[lag]\ndead_time_rise = 0.005\ntime_constant_rise = 0.011\n"
                 "dead_time_fall = 0.012\ntime_constant_fall = 0.02\n")
    s = load_settings(f)
    assert s.model == "bench"
    assert (s.damper.cs, s.damper.a1, s.damper.a2, s.damper.a3) == (1317.0, 18.98, 60.0, 314.77)
    assert (s.lag.dead_time_rise, s.lag.time_constant_rise, s.lag.dead_time_fall, s.lag.time_constant_fall) == (
        0.005, 0.011, 0.012, 0.02)
    assert load_settings(f, model="quarter", rate=1000, seed=3).model == "quarter"


def test_deprecated_preset_seed_is_the_chapter_damper_with_a_warning(tmp_path, capsys, monkeypatch):
    from controllers import params

    monkeypatch.setattr(params, "_warned", set())
    f = tmp_path / "old.toml"
    f.write_text('[damper]\npreset = "seed"\n')
    assert load_settings(f).damper == params.CHAPTER_DAMPER
    assert capsys.readouterr().err == "warning: preset name 'seed' is deprecated, use 'chapter'\n"
    f.write_text('[damper]\npreset = "seeds"\n')
    with pytest.raises(ConfigError, match=r"config damper\.preset: expected one of 'automotive', 'chapter'"):
        load_settings(f)

@pytest.mark.parametrize("text,key,expected", [
    ('[damper]\ncs = "abc"\n', "config damper.cs:", "expected a number >= 0, got 'abc'"),
    ("[posts]\nbandwidth_hz = -3\n", "config posts.bandwidth_hz:", "expected a number > 0"),
    ("[plant]\nsubsteps = 2.5\n", "config plant.substeps:", "expected an integer"),
    ('[plant]\nmodel = "half"\n', "config plant.model:", "expected one of 'quarter', 'full', 'bench'"),
    ("[lag]\ndeadtime_rise = 0.01\n", "config lag.deadtime_rise:", "unknown key"),
    ("[sensors]\nnoise = 1\n", "config sensors.noise:", "expected true or false"),
    ("[driver]\nfailsafe_current_a = 3.0\n", "config driver.failsafe_current_a:", "expected a number in [0, 2] A"),
    ("[damper]\na2 = -900.0\n", "config damper:", "Bingham"),
    ("plant = 3\n", "config plant:", "expected a table"),
])
def test_errors_are_one_line_naming_the_key(tmp_path, text, key, expected):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_settings(f)
    msg = str(exc.value)
    assert msg.startswith(key) and expected in msg and "\n" not in msg


def test_load_toml_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\n")
    with pytest.raises(ConfigError, match="TOML syntax error"):
        load_toml(bad)


def test_validator_required_and_nested():
    schema = {"a": {"b": Field(number(gt=0))}, "c": Field(number(), 1.0)}
    assert validate({"a": {"b": 2}}, schema) == {"a": {"b": 2.0}, "c": 1.0}
    with pytest.raises(ConfigError, match=r"^config a\.b: missing$"):
        validate({}, schema)
    with pytest.raises(ConfigError, match="nan"):
        validate({"a": {"b": float("nan")}}, schema)


def test_keys_doc_lists_every_section():
    doc = "\n".join(keys_doc())
    for key in ("plant.sample_rate_hz", "damper.cs", "lag.dead_time_rise", "posts.bandwidth_hz",
                "shaker.drive_timeout_s", "driver.watchdog_s", "sensors.accel_std_mps2", "bench.sgn_band_mps"):
        assert key in doc


def test_cli_bad_config_is_one_line_nonzero(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[posts]\nstroke_m = 'x'\n")
    r = subprocess.run([sys.executable, "-m", "rig.cli", "plant", "--config", str(f), "--bus", "rigvbus:cfgtest"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert r.stderr.strip().count("\n") == 0 and "posts.stroke_m" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "rig.cli", "plant", "--bus", "nosuchiface:x", "--max-samples", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
