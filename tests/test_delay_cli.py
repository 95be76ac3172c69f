"""`rig design delay-margin` and `rig design chapter-tables` (short): JSON contract, LMI <= exact,
and the Tables 4.7/4.8 shape."""
import json

import pytest

from rig.cli import main


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("controller", ["I", "II"])
@pytest.mark.parametrize("gains", ["designed", "chapter"])
def test_delay_margin_json(capsys, controller, gains):
    d = _json(capsys, ["design", "delay-margin", "--controller", controller, "--gains", gains, "--json"])
    assert {"exact_margin_s", "lmi_margin_s", "chapter_critical_lag_s"} <= set(d)
    if d["exact_margin_s"] is not None and d["lmi_margin_s"] is not None:
        assert 0 < d["lmi_margin_s"] <= d["exact_margin_s"]
    if controller == "II":
        assert d["exact_margin_s"] is not None  # the reaching law fighting the lag bounds it
    if controller == "I" and gains == "designed":
        # the exact predictor makes the matched loop delay-free: infinite margin (null)
        assert d["exact_margin_s"] is None and d["stable_at_tau"] and d["predictor"] == "exact"


def test_delay_margin_integral_form_of_controller_i(capsys):
    d = _json(capsys, ["design", "delay-margin", "--controller", "I", "--predictor", "integral", "--json"])
    assert d["exact_margin_s"] > 0.1 and d["stable_at_tau"]
    assert 0 < d["lmi_margin_s"] <= d["exact_margin_s"]


def test_delay_margin_old_preset_name_seed_is_the_chapter_with_a_warning(capsys, monkeypatch):
    from controllers import params

    monkeypatch.setattr(params, "_warned", set())
    assert main(["design", "delay-margin", "--gains", "seed", "--damper", "seed", "--json"]) == 0
    out, err = capsys.readouterr()
    assert "warning: preset name 'seed' is deprecated, use 'chapter'\n" in err
    d = json.loads(out)
    new = _json(capsys, ["design", "delay-margin", "--gains", "chapter", "--damper", "chapter", "--json"])
    assert d == new and (d["gains"], d["damper"], d["cs_ns_per_m"]) == ("chapter", "chapter", 1317.0)


def test_delay_margin_bad_input_is_one_line(capsys):
    assert main(["design", "delay-margin", "--tau", "-0.5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("rig design: error:") and "Traceback" not in "".join(err)


def test_chapter_tables_shape(capsys):
    t = _json(capsys, ["design", "chapter-tables", "--damper", "automotive", "--duration", "6", "--json"])
    m = t["margins"]
    assert m["I"]["exact_margin_s"] is None or m["II"]["exact_margin_s"] < m["I"]["exact_margin_s"]
    rows_i = {r["lag_ms"]: r for r in t["table_4_7"]["ideal"]}
    rows_ii = {r["lag_ms"]: r for r in t["table_4_8"]["ideal"]}
    # the chapter's printed rows beside ours (Tables 4.7 and 4.8 at 0 ms)
    assert rows_i[0.0]["chapter"]["body_accel_mps2"] == 0.374 and rows_ii[0.0]["chapter"]["body_accel_mps2"] == 0.353
    assert t["chapter_critical_lag_s"] == 0.032
    # controller II degrades faster than controller I over 0-30 ms ...
    grow_i = rows_i[30.0]["body_accel_mps2"] / rows_i[0.0]["body_accel_mps2"]
    grow_ii = rows_ii[30.0]["body_accel_mps2"] / rows_ii[0.0]["body_accel_mps2"]
    assert grow_ii > grow_i
    # ... and each loses stability near its computed margin (rows at 0.9x and 1.1x). With
    # its exact predictor controller I's loop is delay-free (margin infinite, null): it must
    # then stay stable at every lag of the table.
    for rows, key in ((t["table_4_7"]["ideal"], "I"), (t["table_4_8"]["ideal"], "II")):
        if m[key]["exact_margin_s"] is None:
            assert all(r["stable"] for r in rows), key
            continue
        tau = 1000 * m[key]["exact_margin_s"]
        near = {round(r["lag_ms"] / tau, 1): r["stable"] for r in rows if abs(r["lag_ms"] / tau - 1) < 0.15}
        assert near == {0.9: True, 1.1: False}
    assert all(r["stable"] for r in t["table_4_7"]["ideal"] if r["lag_ms"] <= 45)
    assert set(t["table_4_6"]) == {"ideal", "mr"}
