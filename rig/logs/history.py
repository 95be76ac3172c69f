"""The RUN-time series of one run, one layout for the loop (rig.loop.shell, as it runs) and the
report (rig.logs.report, from a log).

A :class:`RunHistory` is a ``dict`` of series (what rig.logs.metrics and the plots read):
``t`` [s] (profile step / rate), ``step`` (profile step), and per corner c (FL FR RL RR) the
measured ``post_disp_c`` [m], ``body_accel_c`` [m/s^2], ``deflection_c`` [m], ``tyre_load_c``
[N], ``wheel_accel_c`` [m/s^2] and the commanded ``current_c`` [A], ``force_c`` [N] (wanted by
the law) and ``drive_c`` [m] (post setpoint). The loop appends to lists as it runs; the report
builds numpy arrays from a log's columns; both have exactly these keys (:func:`history_keys`).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from rig import CORNERS

MEASURED = {"post_disp": "POST_DISP", "body_accel": "BODY_ACCEL", "deflection": "DEFLECTION",
            "tyre_load": "TYRE_LOAD", "wheel_accel": "WHEEL_ACCEL"}
"""History quantity -> DBC signal prefix of the DAQ sample (values in SI)."""
COMMANDED = ("current", "force", "drive")


def history_keys() -> list[str]:
    """Every key of a RunHistory, in order."""
    return ["t", "step", *(f"{q}_{c}" for c in CORNERS for q in (*MEASURED, *COMMANDED))]


class RunHistory(dict[str, Any]):
    """The series of the module doc at loop ``rate`` [Hz]: ``columns`` (a mapping with
    exactly :func:`history_keys`, e.g. numpy arrays read from a log), or empty lists that
    :meth:`append` fills one RUN sample at a time."""

    def __init__(self, rate: float, columns: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        self.rate = float(rate)
        keys = history_keys()
        if columns is not None:
            if sorted(columns) != sorted(keys):
                raise ValueError(f"a run history has the keys {keys}, not {sorted(columns)}")
            self.update((k, columns[k]) for k in keys)
            self._lists: list[list[float]] | None = None
            return
        lists: list[list[float]] = [[] for _ in keys]
        self.update(zip(keys, lists))
        self._lists = lists
        self._t, self._step = lists[0], lists[1]
        self._columns = [(self[f"{q}_{c}"], f"{key}_{c}") for c in CORNERS for q, key in MEASURED.items()]
        self._commanded = [(self[f"current_{c}"], self[f"force_{c}"], self[f"drive_{c}"]) for c in CORNERS]

    def append(self, step: int, values: Mapping[str, float], currents: Sequence[float],
               forces: Sequence[float], drive: Sequence[float]) -> None:
        """One RUN sample: profile ``step``; ``values`` the sample's signals by DBC name (a
        missing one is 0); ``currents``, ``forces`` (empty: 0), ``drive`` per corner."""
        if self._lists is None:
            raise TypeError("a run history read from columns is not appended to")
        self._t.append(step / self.rate)
        self._step.append(step)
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
