"""Write docs/foxglove_layout.json: the Foxglove layout for a rig run, live (`rig run --live`)
or from its MCAP log. Per corner a column of plots (accelerations, deflection and post,
tyre load, coil current commanded and measured, wanted force); above them the mode and the
shaker state as state transitions, the drop / saturation counts, and the event log.

    python scripts/make_foxglove_layout.py [--out docs/foxglove_layout.json]

The file is the layout JSON that Foxglove's "Import from file" takes (panels by id in
``configById``, the split tree in ``layout``); it names only topics and fields that rig.logs.mcaplog
writes, and tests/test_live.py checks that every path resolves in a real run's log.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

CORNERS = ("FL", "FR", "RL", "RR")
OUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove_layout.json"
STATUS_DRV = '/rig/status{frame=="DRV_STATUS"}'
STATUS_SHAKER = '/rig/status{frame=="SHAKER_STATUS"}'


def _series(path: str, label: str) -> dict:
    return {"value": path, "enabled": True, "timestampMethod": "receiveTime", "label": label}


def _plot(title: str, series: list[tuple[str, str]], following: float = 10.0) -> dict:
    return {"title": title, "paths": [_series(p, label) for p, label in series], "showXAxisLabels": True,
            "showYAxisLabels": True, "showLegend": True, "legendDisplay": "floating",
            "showPlotValuesInLegend": True, "isSynced": True, "xAxisVal": "timestamp",
            "followingViewWidth": following}


def corner_plots(c: str) -> list[tuple[str, dict]]:
    return [
        (f"Plot!{c}_accel", _plot(f"{c} acceleration [m/s^2]", [
            (f"/rig/sample.BODY_ACCEL_{c}", "body"), (f"/rig/sample.WHEEL_ACCEL_{c}", "wheel")])),
        (f"Plot!{c}_disp", _plot(f"{c} displacement [m]", [
            (f"/rig/sample.DEFLECTION_{c}", "deflection"), (f"/rig/sample.POST_DISP_{c}", "post"),
            (f"/rig/command.drive_{c}", "post setpoint")])),
        (f"Plot!{c}_load", _plot(f"{c} tyre load [N]", [(f"/rig/sample.TYRE_LOAD_{c}", "tyre load")])),
        (f"Plot!{c}_current", _plot(f"{c} coil current [A]", [
            (f"/rig/command.current_{c}", "commanded"), (f"{STATUS_DRV}.COIL_CURRENT_{c}", "measured")])),
        (f"Plot!{c}_force", _plot(f"{c} wanted damper force [N]", [(f"/rig/force.{c}", "wanted")])),
    ]


def split(items: list, direction: str):
    """A mosaic tree of equal parts."""
    if len(items) == 1:
        return items[0]
    half = len(items) // 2
    return {"first": split(items[:half], direction), "second": split(items[half:], direction),
            "direction": direction, "splitPercentage": 100.0 * half / len(items)}


def layout() -> dict:
    config: dict[str, dict] = {}
    columns = []
    for c in CORNERS:
        ids = []
        for pid, cfg in corner_plots(c):
            config[pid] = cfg
            ids.append(pid)
        columns.append(split(ids, "column"))
    config["StateTransitions!mode"] = {"paths": [
        {"value": "/rig/command.mode", "timestampMethod": "receiveTime", "label": "loop mode"},
        {"value": f"{STATUS_SHAKER}.STATE", "timestampMethod": "receiveTime", "label": "shaker state"},
        {"value": f"{STATUS_DRV}.FAILSAFE", "timestampMethod": "receiveTime", "label": "driver fail-safe"},
    ], "isSynced": True}
    config["Plot!counts"] = _plot("drops, misses, saturation [count]", [
        ("/rig/counts.dropped_total", "dropped frames"), ("/rig/counts.missed_periods", "missed periods"),
        ("/rig/counts.deadline_misses", "deadline misses"), ("/rig/counts.incomplete_samples", "incomplete samples"),
    ])
    config["RawMessages!events"] = {"topicPath": "/rig/event", "diffEnabled": False, "expansion": "all"}
    top = {"first": "StateTransitions!mode",
           "second": {"first": "Plot!counts", "second": "RawMessages!events", "direction": "row",
                      "splitPercentage": 50.0},
           "direction": "row", "splitPercentage": 50.0}
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1.0},
            "layout": {"first": top, "second": split(columns, "row"), "direction": "column",
                       "splitPercentage": 18.0}}


def paths(lay: dict) -> list[str]:
    """Every message path a panel of ``lay`` reads."""
    out = []
    for cfg in lay["configById"].values():
        out += [p["value"] for p in cfg.get("paths", [])]
        if "topicPath" in cfg:
            out.append(cfg["topicPath"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    Path(args.out).write_text(json.dumps(layout(), indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
