"""Bench identification of the MR damper over the bus (seed 4.4.2.1, Table 4.4; eq. 4.32).

A BenchSession plays a rig.bench_schedule schedule against the single-damper bench
(`rig plant --model bench` or a real tester on SocketCAN): per BENCH_FORCE sample it
records force, rod displacement and velocity, and answers with RIG_HEARTBEAT,
RIG_DRIVE_CMD (POST_SETPOINT_FL = rod setpoint) and RIG_DAMPER_CMD (COIL_CURRENT_FL,
SAMPLE_ECHO). Every frame goes to the raw MCAP log. The analysis is controllers.identification.

Time base: sample index / rate. The plant (lockstep or real time) applies the command that
answers sample k from sample k on, so a step commanded in answer to sample k starts at
t = k / rate; on a real bench this includes the bus and driver latency, as it should.
"""
from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from controllers.identification import (
    LAG_DEFINITION,
    LAG_FIGURES,
    BinghamFit,
    NoResponseError,
    StepLag,
    analyse_step,
    bingham_shape,
    coulomb_curve,
    force_response,
    lag_model_from_steps,
    settled_forces,
    summarise_lags,
    within_window_slope,
)
from rig.bench_schedule import BenchSchedule
from rig.codec import Codec
from rig.errors import RigError
from rig.mcaplog import McapLog

# Table 4.4 of the seed: response lag [ms] per transition.
SEED_TABLE_4_4_MS = {
    "0-0.5A": 20.7, "0-1.0A": 22.4, "0-1.5A": 20.3, "0-2.0A": 21.6,
    "0.5-0A": 26.4, "1.0-0A": 25.6, "1.5-0A": 27.7, "2.0-0A": 26.3,
}


@dataclass
class BenchRecord:
    """Per-sample arrays of one schedule played on the bench (NaN where a sample was lost)."""

    rate: float
    force: np.ndarray          # [N]
    rod_disp: np.ndarray       # [m]
    rod_vel: np.ndarray        # [m/s]
    current_cmd: np.ndarray    # [A], commanded in answer to each sample
    lost: int = 0

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.force.size) / self.rate


class BenchSession:
    """Talk to the bench over ``bus`` (a python-can bus) at ``rate`` [Hz]."""

    def __init__(self, bus, rate: float = 500.0, codec: Codec | None = None,
                 log: McapLog | None = None, start_timeout: float = 5.0,
                 sample_timeout: float = 1.0, clock: Callable[[], float] = time.monotonic):
        self.bus = bus
        self.rate = rate
        self.codec = codec or Codec()
        self.log = log
        self.start_timeout = start_timeout
        self.sample_timeout = sample_timeout
        self._clock = clock
        self._t0 = clock()
        self._bench_id = self.codec.frame_id("BENCH_FORCE")

    def _now(self) -> float:
        return self._clock() - self._t0

    def _send(self, name: str, values: dict, counter: int | None = None) -> None:
        msg = self.codec.encode(name, values, counter)
        self.bus.send(msg)
        if self.log is not None:
            self.log.frame(self._now(), msg.arbitration_id, msg.data, "tx", timestamp=msg.timestamp or None)

    def _tick(self, mode: str, rod: float, current: float, echo: int) -> None:
        self._send("RIG_HEARTBEAT", {"MODE": mode})
        self._send("RIG_DRIVE_CMD", {"POST_SETPOINT_FL": rod})
        self._send("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": current, "SAMPLE_ECHO": echo % 16})

    def _next_sample(self, deadline: float, idle_heartbeat: bool):
        """Next valid BENCH_FORCE frame before ``deadline`` (session time), or None."""
        last_hb = -1.0
        while True:
            now = self._now()
            if now >= deadline:
                return None
            if idle_heartbeat and now - last_hb >= 0.02:
                self._send("RIG_HEARTBEAT", {"MODE": "IDLE"})
                last_hb = now
            msg = self.bus.recv(timeout=min(0.02, deadline - now))
            if msg is None:
                continue
            if self.log is not None:
                self.log.frame(self._now(), msg.arbitration_id, msg.data, "rx", timestamp=msg.timestamp)
            if msg.arbitration_id != self._bench_id:
                continue
            frame = self.codec.decode(msg, msg.timestamp)
            if frame is not None:
                return frame

    def play(self, schedule: BenchSchedule, progress: Callable[[int, int], None] | None = None) -> BenchRecord:
        """Play ``schedule`` sample by sample; RigError when the bench does not answer."""
        n = schedule.samples
        force = np.full(n, np.nan)
        disp = np.full(n, np.nan)
        vel = np.full(n, np.nan)
        first = self._next_sample(self._now() + self.start_timeout, idle_heartbeat=True)
        if first is None:
            raise RigError(
                f"bench does not answer: no valid BENCH_FORCE frame within {self.start_timeout:g} s "
                "(is `rig plant --model bench` running on this bus?)"
            )
        # Settle at the schedule's start point with the first current before counting.
        frame = first
        k = 0
        last_counter = frame.counter
        lost = 0
        report_every = max(int(self.rate), 1)
        while True:
            force[k] = frame.values["FORCE"]
            disp[k] = frame.values["ROD_DISP"]
            vel[k] = frame.values["ROD_VEL"]
            self._tick("RUN", float(schedule.rod_setpoint[k]), float(schedule.current[k]), frame.counter)
            if progress is not None and k % report_every == 0:
                progress(k, n)
            frame = self._next_sample(self._now() + self.sample_timeout, idle_heartbeat=False)
            if frame is None:
                raise RigError(
                    f"bench stopped answering at t={k / self.rate:.2f} s: no BENCH_FORCE for "
                    f"{self.sample_timeout:g} s"
                )
            step = (frame.counter - last_counter) % 16 or 16
            last_counter = frame.counter
            lost += step - 1
            k += step
            if k >= n:
                break
        # Leave the damper unpowered and the rod where the schedule ended.
        self._tick("IDLE", float(schedule.rod_setpoint[-1]), 0.0, frame.counter)
        if progress is not None:
            progress(n, n)
        return BenchRecord(self.rate, force, disp, vel, schedule.current.copy(), lost)


def analyse_lag_record(record: BenchRecord, schedule: BenchSchedule) -> list[StepLag]:
    """Lag figures of every step of a lag-test record (NoResponseError -> RigError).

    First pass: the viscous part cs v is taken out of the force, with cs from the settled
    windows against the measured rod velocity (the rod's speed ripples under a quantised
    setpoint); the settled force before and after every step gives the force curve |F|(I).
    Second pass: each step's lag fitted with that curve's shape factor.
    """
    t = record.t
    settle = int(0.1 * record.rate)
    settled_f, settled_v = [], []
    for event in schedule.steps:
        for k0 in (event.sample - settle, event.sample + event.hold_samples - settle):
            if k0 >= 0:
                settled_f.append(record.force[k0:k0 + settle])
                settled_v.append(record.rod_vel[k0:k0 + settle])
    cs = within_window_slope(settled_f, settled_v)
    coil_force = record.force - cs * record.rod_vel
    windows = []
    for event in schedule.steps:
        lo = max(event.sample - event.hold_samples // 2, 0)
        hi = min(event.sample + event.hold_samples, record.force.size)
        f = coil_force[lo:hi]
        ok = np.isfinite(f)
        windows.append((event, t[lo:hi][ok], f[ok]))
    levels_i, levels_f = [], []
    try:
        for event, tw, fw in windows:
            before, after = settled_forces(tw, fw, event.sample / record.rate)
            levels_i += [event.current_from, event.current_to]
            levels_f += [abs(before), abs(after)]
        curve = coulomb_curve(np.array(levels_i), np.array(levels_f))
    except ValueError as exc:
        raise RigError(f"lag test record cannot be analysed: {exc}") from None
    steps = []
    for event, tw, fw in windows:
        try:
            steps.append(analyse_step(tw, fw, event.sample / record.rate, event.current_from, event.current_to,
                                      shape=bingham_shape(curve, event.current_from, event.current_to)))
        except NoResponseError as exc:
            raise RigError(f"{exc} at t={event.sample / record.rate:.2f} s; no lag reported") from None
        except ValueError as exc:
            raise RigError(f"step at t={event.sample / record.rate:.2f} s cannot be analysed: {exc}") from None
    return steps


def lag_result(steps: list[StepLag], rate: float, repeats: int) -> dict:
    """The result file `rig run --lag-file` takes: summary per transition and a lag model."""
    model = lag_model_from_steps(steps)
    summary = summarise_lags(steps)
    rising = [s.t63 for s in steps if s.rising]
    falling = [s.t63 for s in steps if not s.rising]
    return {
        "kind": "rig.identify-lag",
        "definition": LAG_DEFINITION,
        "rate_hz": rate,
        "repeats": repeats,
        "transitions": summary,
        "lag_model": asdict(model),
        # Controller I's tau: the mean response lag over rising and falling steps [s].
        "tau_s": float(np.mean(rising + falling)),
        "rise_t63_s": float(np.mean(rising)),
        "fall_t63_s": float(np.mean(falling)),
        "steps": [s.as_dict() for s in steps],
    }


def load_lag_result(path: str | Path) -> dict:
    """Read a `rig identify-lag` result file; RigError with one line when it is not one."""
    from rig.inputs import read_text  # bounded, regular file, UTF-8

    try:
        data = json.loads(read_text(path, "lag file"))
    except json.JSONDecodeError as exc:
        raise RigError(f"lag file {path} is not JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict) or data.get("kind") != "rig.identify-lag":
        raise RigError(f"lag file {path} is not a `rig identify-lag` result")
    tau = data.get("tau_s")
    model = data.get("lag_model")
    if not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau < 0 or not isinstance(model, dict):
        raise RigError(f"lag file {path}: missing or bad tau_s / lag_model")
    return data


def lag_table(summary: dict) -> str:
    """Table 4.4-like text: per transition mean +- std [ms] of each figure, seed's t63 beside."""
    head = f"{'transition':>10} " + " ".join(f"{f:>15}" for f in LAG_FIGURES) + f" {'seed τ':>7}"
    lines = [head, "-" * len(head)]
    order = sorted(summary, key=lambda lab: (not lab.startswith("0-"), lab))
    for label in order:
        row = summary[label]
        cells = " ".join(f"{row[f]['mean'] * 1e3:7.2f}±{row[f]['std'] * 1e3:5.2f}ms"[:15].rjust(15) for f in LAG_FIGURES)
        seed = SEED_TABLE_4_4_MS.get(label)
        lines.append(f"{label:>10} {cells} {seed if seed is not None else '':>7}")
    return "\n".join(lines)


def plot_lag_steps(record: BenchRecord, schedule: BenchSchedule, steps: list[StepLag], out_dir: Path) -> list[Path]:
    """One PNG per transition: every repeat's normalised force response and its fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    t = record.t
    by_label: dict[str, list[tuple]] = {}
    for event, step in zip(schedule.steps, steps):
        by_label.setdefault(step.label, []).append((event, step))
    paths = []
    for label, items in by_label.items():
        fig, ax = plt.subplots(figsize=(7, 4))
        for event, step in items:
            lo = event.sample - 10
            hi = min(event.sample + event.hold_samples, record.force.size)
            ts = (t[lo:hi] - event.sample / record.rate) * 1e3
            f = record.force[lo:hi]
            f_before = np.nanmean(record.force[event.sample - int(0.1 * record.rate):event.sample])
            r = (f - f_before) / step.force_change
            ax.plot(ts, r, ".", ms=3, alpha=0.6)
        mean_dead = np.mean([s.dead_time for _, s in items])
        mean_tc = np.mean([s.time_constant for _, s in items])
        mean_shape = np.mean([s.shape for _, s in items])
        tf = np.linspace(0, 0.2, 400)
        ax.plot(tf * 1e3, force_response(tf, mean_dead, mean_tc, mean_shape), "k-", lw=1.5,
                label=f"fit: dead {mean_dead * 1e3:.1f} ms + T {mean_tc * 1e3:.1f} ms")
        t63 = np.mean([s.t63 for _, s in items])
        ax.axvline(t63 * 1e3, color="r", ls="--", lw=1, label=f"t63 = {t63 * 1e3:.1f} ms")
        ax.axhline(0.63, color="grey", lw=0.5)
        ax.set_xlim(-20, 200)
        ax.set_xlabel("time after the commanded step [ms]")
        ax.set_ylabel("normalised force change [-]")
        ax.set_title(f"MR damper current step {label} ({len(items)} steps: repeats x 2 strokes)")
        ax.legend(loc="lower right")
        ax.grid(True, alpha=0.3)
        path = out_dir / f"lag_{label.replace('.', 'p')}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def force_velocity_data(record: BenchRecord, schedule: BenchSchedule) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(velocity [m/s], current [A], force [N]) from the settled windows of a force-velocity test."""
    vel, cur, frc = [], [], []
    for k0, k1, current in schedule.windows:
        v = record.rod_vel[k0:k1]
        f = record.force[k0:k1]
        ok = np.isfinite(v) & np.isfinite(f)
        vel.append(v[ok])
        frc.append(f[ok])
        cur.append(np.full(int(ok.sum()), current))
    return np.concatenate(vel), np.concatenate(cur), np.concatenate(frc)


def plot_force_velocity(vel, cur, frc, fit: BinghamFit, path: Path) -> Path:
    """Force-velocity plot per current with the fitted Bingham curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 5))
    for current in np.unique(cur):
        sel = cur == current
        (line,) = ax.plot(vel[sel] * 1e3, frc[sel], ".", ms=2, alpha=0.4)
        vv = np.linspace(vel.min(), vel.max(), 400)
        ff = fit.cs * vv + (fit.a1 * current**2 + fit.a2 * current + fit.a3) * np.sign(vv)
        ax.plot(vv * 1e3, ff, "-", color=line.get_color(), lw=1.2, label=f"{current:.1f} A")
    ax.set_xlabel("rod velocity [mm/s]")
    ax.set_ylabel("damper force [N]")
    ax.set_title(f"Bingham fit: cs={fit.cs:.0f} N s/m, a1={fit.a1:.1f}, a2={fit.a2:.1f}, a3={fit.a3:.1f} "
                 f"(R²={fit.r_squared:.4f})", fontsize=9)
    ax.legend(title="coil current")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
