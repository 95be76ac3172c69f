"""The RUN-time series of one run, one layout for the loop (rig.loop.shell, as it runs) and the
report (rig.logs.report, from a log).

A :class:`RunHistory` is a ``dict[str, list[float]]`` (what rig.logs.metrics and the plots
read): ``t`` [s from the first RUN sample], ``step`` (profile step), and per corner c
(FL FR RL RR) the measured ``post_disp_c`` [m], ``body_accel_c`` [m/s^2], ``deflection_c`` [m],
``tyre_load_c`` [N], ``wheel_accel_c`` [m/s^2] and the commanded ``current_c`` [A],
``force_c`` [N] (wanted by the law) and ``drive_c`` [m] (post setpoint).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

from rig import CORNERS

MEASURED = {"post_disp": "POST_DISP", "body_accel": "BODY_ACCEL", "deflection": "DEFLECTION",
            "tyre_load": "TYRE_LOAD", "wheel_accel": "WHEEL_ACCEL"}
"""History quantity -> DBC signal prefix of the DAQ sample (values in SI)."""
COMMANDED = ("current", "force", "drive")


class RunHistory(dict[str, list[float]]):
    """The series of the module doc, all empty to begin with; :meth:`append` adds one RUN sample."""

    def __init__(self) -> None:
        super().__init__()
        self["t"] = []
        self["step"] = []
        for c in CORNERS:
            for q in (*MEASURED, *COMMANDED):
                self[f"{q}_{c}"] = []
        self._columns = [(self[f"{q}_{c}"], f"{key}_{c}") for c in CORNERS for q, key in MEASURED.items()]
        self._commanded = [(self[f"current_{c}"], self[f"force_{c}"], self[f"drive_{c}"]) for c in CORNERS]

    def append(self, step: int, t: float, values: Mapping[str, float], currents: Sequence[float],
               forces: Sequence[float], drive: Sequence[float]) -> None:
        """One RUN sample: profile ``step`` at ``t`` [s]; ``values`` the sample's signals by DBC
        name (a missing one is 0); ``currents``, ``forces`` (empty: 0), ``drive`` per corner."""
        self["t"].append(t)
        self["step"].append(step)
        get = values.get
        for column, key in self._columns:
            column.append(get(key, 0.0))
        for i, (current, force, setpoint) in enumerate(self._commanded):
            current.append(currents[i])
            force.append(forces[i] if forces else 0.0)
            setpoint.append(drive[i])

    @property
    def samples(self) -> int:
        """RUN samples held."""
        return len(self["t"])
