"""Bench identification through the real path: `rig identify-lag` / `rig identify-damper`
start the virtual bench (`rig plant --model bench`) as a separate process and talk to it
only over the virtual bus with the DBC."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from controllers.identification import expected_step_times
from controllers.params import AUTOMOTIVE_DAMPER, CHAPTER_DAMPER, BinghamParams, LagParams


def rig(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def write_config(path: Path, lag: LagParams, damper: BinghamParams) -> Path:
    path.write_text(
        "[lag]\n"
        f"dead_time_rise = {lag.dead_time_rise}\ntime_constant_rise = {lag.time_constant_rise}\n"
        f"dead_time_fall = {lag.dead_time_fall}\ntime_constant_fall = {lag.time_constant_fall}\n"
        "[damper]\n"
        f"cs = {damper.cs}\na1 = {damper.a1}\na2 = {damper.a2}\na3 = {damper.a3}\n"
        f"i_min = {damper.i_min}\ni_max = {damper.i_max}\n"
    )
    return path


CASES = {
    "default": (LagParams(), AUTOMOTIVE_DAMPER),
    "asymmetric": (LagParams(0.004, 0.010, 0.015, 0.025), AUTOMOTIVE_DAMPER),
    "chapter-damper": (LagParams(0.012, 0.008, 0.006, 0.022), CHAPTER_DAMPER),
}


@pytest.mark.parametrize("case", CASES)
def test_identified_lag_matches_configured_response(case, tmp_path):
    lag, damper = CASES[case]
    config = write_config(tmp_path / "bench.toml", lag, damper)
    repeats = 3 if case == "chapter-damper" else 1  # the chapter's damper's 30 N steps need averaging
    out = tmp_path / "out"
    proc = rig("identify-lag", "--config", str(config), "--repeats", str(repeats), "--json", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert set(result["transitions"]) == {"0-0.5A", "0-1.0A", "0-1.5A", "0-2.0A",
                                         "0.5-0A", "1.0-0A", "1.5-0A", "2.0-0A"}
    for label, row in result["transitions"].items():
        i0, i1 = (float(x) for x in label[:-1].split("-"))
        expected = expected_step_times(lag, damper, i0, i1)
        # Stated tolerance: the Table 4.4 figure (t63) and t10 within 0.5 ms; t90 sits on the
        # flat tail where 1 N of sensor resolution moves it more, so 1 ms.
        assert row["t63"]["mean"] == pytest.approx(expected["t63"], abs=5e-4), label
        assert row["t10"]["mean"] == pytest.approx(expected["t10"], abs=5e-4), label
        assert row["t90"]["mean"] == pytest.approx(expected["t90"], abs=1e-3), label
    # rising vs falling kept apart, and the lag model file is there for `rig run --lag-file`
    saved = json.loads((out / "lag.json").read_text())
    assert saved["kind"] == "rig.bench.identify-lag"
    assert saved["rise_t63_s"] == pytest.approx(
        sum(expected_step_times(lag, damper, 0.0, c)["t63"] for c in (0.5, 1.0, 1.5, 2.0)) / 4, abs=5e-4)
    assert len(list(out.glob("lag_*.png"))) == 8
    assert (out / "identify-lag.mcap").stat().st_size > 10_000


def test_bingham_recovered_within_5_percent(tmp_path):
    out = tmp_path / "out"
    proc = rig("identify-damper", "--json", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    fit = json.loads(proc.stdout)
    for name in ("cs", "a1", "a2", "a3"):
        assert fit[name] == pytest.approx(getattr(AUTOMOTIVE_DAMPER, name), rel=0.05), name
    assert fit["r_squared"] > 0.99
    assert (out / "force_velocity.png").exists()
    assert (out / "identify-damper.mcap").exists()


def test_bench_that_does_not_answer_is_refused(tmp_path):
    proc = rig("identify-lag", "--bus", f"rigvbus:nobody-{tmp_path.name}", "--out", str(tmp_path), timeout=60)
    assert proc.returncode != 0
    assert "bench does not answer" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""


def test_force_that_never_responds_gives_no_lag(tmp_path):
    # A driver whose range tops out at 1 mA: the coil current, and so the force, cannot change.
    config = tmp_path / "dead.toml"
    config.write_text("[damper]\ni_max = 0.001\n[driver]\nfailsafe_current_a = 0.0\n")
    proc = rig("identify-lag", "--config", str(config), "--repeats", "1", "--json", "--out", str(tmp_path))
    assert proc.returncode != 0
    assert "did not respond" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""


def test_bad_arguments_one_line_error(tmp_path):
    proc = rig("identify-lag", "--repeats", "0", "--out", str(tmp_path))
    assert proc.returncode != 0
    assert "repeats must be >= 1" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = rig("identify-damper", "--currents", "0,x", "--out", str(tmp_path))
    assert proc.returncode != 0 and "--currents" in proc.stderr and "Traceback" not in proc.stderr


def test_identification_output_configures_controller_i(tmp_path):
    """`rig identify-lag` writes lag.json; `rig run --lag-file` takes controller I's tau and
    the loop's coil-lag model from it, and the run goes through."""
    from controllers.params import LagParams
    from rig.loop.run import RunConfig, build_core

    config = write_config(tmp_path / "bench.toml", LagParams(0.012, 0.010, 0.015, 0.020), AUTOMOTIVE_DAMPER)
    out = tmp_path / "ident"
    proc = rig("identify-lag", "--config", str(config), "--repeats", "1", "--json", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    result = json.loads((out / "lag.json").read_text())
    _, _, controls = build_core(RunConfig(controller="I", profile="random", duration=2.0, lag_file=str(out / "lag.json")))
    law = controls[0].law
    assert law.tau == pytest.approx(result["tau_s"])
    assert result["tau_s"] == pytest.approx(0.5 * (result["rise_t63_s"] + result["fall_t63_s"]), rel=0.05)
    belief = controls[0].belief
    dt = 1 / 500
    assert belief.n_rise == round(result["lag_model"]["dead_time_rise"] / dt)
    assert belief.n_fall == round(result["lag_model"]["dead_time_fall"] / dt)
    assert belief.n_fall > belief.n_rise  # 15 ms falling against 12 ms rising, as configured
    run = rig("run", "--controller", "I", "--duration", "3", "--no-log", "--json",
              "--lag-file", str(out / "lag.json"))
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["exit_reason"] == "completed"
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "something else"}')
    run = rig("run", "--duration", "3", "--no-log", "--lag-file", str(bad))
    assert run.returncode != 0 and "not a `rig identify-lag` result" in run.stderr and "Traceback" not in run.stderr
