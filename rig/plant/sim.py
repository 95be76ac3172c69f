"""The plant on simulated time, without a bus or a clock: model + coil lags + driver + shaker +
sensors. `rig.plant.node` feeds it decoded frames and sends what it returns.

Timing: sample n is the state at t_n = n dt. Frames handled before `step()` act from t_n
(lockstep: the controller's answer to sample n; real time: the latest commands). `step()`
advances to t_{n+1}; `sample()` then returns the frames of sample n+1.

Sensors: Gaussian noise (std per signal kind, `[sensors]`) is added to the true value; the
codec then quantises to the DBC resolution on encode. Signals of corners a model does not
have are 0 (no noise). Noise comes in blocks from numpy's PCG64 seeded by `plant.seed`.
"""
from __future__ import annotations

import numpy as np

from rig import CORNERS
from rig.plant.devices import Driver, Shaker, random_challenge, seeded_challenges
from rig.plant.lag import CoilLag
from rig.plant.models import make_model
from rig.plant.settings import PlantSettings
from rig.wire.codec import corner_signals

NOISE_KEYS = {
    "accel": "accel_std_mps2",
    "disp": "disp_std_m",
    "load": "load_std_n",
    "force": "force_std_n",
    "vel": "vel_std_mps",
}
_BLOCK = 512
STATUS_SIGNALS = {
    "DRV_STATUS": (*corner_signals("COIL_CURRENT"), "WATCHDOG", "FAULT", "FAILSAFE"),
    "SHAKER_STATUS": ("STATE", "CAUSE", "CHALLENGE"),
    "DRV_LATCH": ("LATCHED", "CAUSE", "CHALLENGE"),
}


class Plant:
    """See module doc. `drv_period_s`/`shaker_period_s` are the status frames' cycle times
    (DRV_LATCH goes with SHAKER_STATUS). `challenge_seed`: None draws the latch challenges
    from the OS's random source (a restarted plant never repeats a challenge); an int makes
    them reproducible (tests comparing runs frame for frame)."""

    def __init__(self, settings: PlantSettings, drv_period_s: float = 0.010, shaker_period_s: float = 0.020,
                 challenge_seed: int | None = None):
        self.settings = settings
        self.model = model = make_model(settings)
        self.dt = dt = settings.dt
        self.n = 0
        self.t = 0.0
        self.corners = model.corners
        self.damper = settings.damper
        self.coils = [CoilLag(settings.lag) for _ in model.corners]
        drv = settings.section("driver")
        draw = random_challenge if challenge_seed is None else seeded_challenges(challenge_seed)
        self.driver = Driver(len(CORNERS), drv["watchdog_s"], drv["failsafe_current_a"], self.damper.i_min,
                             self.damper.i_max, challenge=draw)
        sh, posts = settings.section("shaker"), settings.section("posts")
        self.shaker = Shaker(len(CORNERS), posts["stroke_m"], sh["feedback_limit_m"], sh["drive_timeout_s"],
                             sh["hold_s"], sh["ramp_rate_mps"], dt, challenge=draw)
        self.drv_every = max(1, round(drv_period_s / dt))
        self.shaker_every = max(1, round(shaker_period_s / dt))
        # sensors
        sens = settings.section("sensors")
        self.noise_on = bool(sens["noise"])
        std: list[float] = []
        live: list[int] = []
        active = set(model.corners)
        kinds = iter(model.noise_kinds)
        live_frames, self._frame_slices = [], []
        for name, sigs in model.sample_frames:
            self._frame_slices.append((name, len(std), len(std) + len(sigs)))
            per_corner = len(sigs) == len(CORNERS)  # car frames: one signal per corner
            live_sigs = []
            for k in range(len(sigs)):
                on = (k in active) if per_corner else True
                kind = next(kinds)  # one per signal, live or not (else the kinds shift)
                if on:
                    live.append(len(std))
                    live_sigs.append(sigs[k])
                std.append(sens[NOISE_KEYS[kind]] if on else 0.0)
            live_frames.append((name, tuple(live_sigs)))
        self.std = np.array(std)
        self.live = live
        """Indices (into the flattened signals of `model.sample_frames`) of the signals of
        corners the model has; the others are 0."""
        self.live_frames = tuple(live_frames)
        """(message, its live signals) of `model.sample_frames`: what `sample_live` fills."""
        # the live signals with noise (indices into `sample_live`)
        self._noisy = [i for i, k in enumerate(live) if std[k] > 0.0]
        self._noise_cols = [live[i] for i in self._noisy]
        self._all_noisy = len(self._noisy) == len(live)
        self.cur_std = np.array([sens["current_std_a"] if c in active else 0.0 for c in range(len(CORNERS))])
        self.rng = np.random.default_rng(settings.seed)
        self._noise: list[list[float]] = []
        self._cnoise: list[list[float]] = []
        self.sample_signals: dict[str, tuple[str, ...]] = {**dict(model.sample_frames), **STATUS_SIGNALS}
        """Signal names of every frame the plant sends, in the order of `sample_values`."""
        # early step (lockstep): the damper command answering sample n cannot act before
        # t_{n+1} when every dead time is at least one sample period
        self.early_ok = min(settings.lag.dead_time_rise, settings.lag.dead_time_fall) >= dt + 1e-9
        self._late_t: float | None = None  # t_n of a step taken before its damper command
        self._fb4 = [0.0] * len(CORNERS)
        self.setpoints = [0.0] * len(CORNERS)
        self.currents_cmd = [0.0] * len(CORNERS)
        self._latch_status_due = False  # a RIG_RESET came: the next sample answers it

    # ---------------------------------------------------------------- inputs
    def on_heartbeat(self, mode: int) -> None:
        self.driver.on_heartbeat(self.t, mode)
        self.shaker.on_heartbeat(self.t, mode)

    def on_reset(self, values: dict) -> tuple[bool, bool]:
        """A RIG_RESET: each node checks its own challenge, and the next sample carries
        SHAKER_STATUS and DRV_LATCH whatever their cadence (the answer `rig reset` waits
        for; sent in the sample, not at once, so the rolling counters of the frames already
        encoded stay in order). Returns (driver cleared, shaker cleared)."""
        self._latch_status_due = True
        return (self.driver.on_reset(self.t, values["DRV_CHALLENGE"]),
                self.shaker.on_reset(self.t, values["SHAKER_CHALLENGE"]))

    def on_damper_cmd(self, values: dict) -> None:
        currents = (values["COIL_CURRENT_FL"], values["COIL_CURRENT_FR"], values["COIL_CURRENT_RL"],
                    values["COIL_CURRENT_RR"])
        # after `step_early` the command keeps the time it has in the normal order (t_n);
        # `end_tick` hands the tick's last command to the coils at that time
        self.driver.on_command(self.t if self._late_t is None else self._late_t, currents)

    def can_step_early(self) -> bool:
        """True when `step_early` gives what `step` after this tick's damper command would:
        every dead time >= one sample period, and the driver neither was fail-safe in the
        last step (the coils then hold its last command) nor is at t_n whatever that command
        says (no e-stop, watchdog not tripped)."""
        d = self.driver
        return self.early_ok and not d.failsafe and not d.estop and (self.t - d.last_cmd_t) <= d.watchdog_s

    def step_early(self) -> None:
        """`step` before this tick's damper command (lockstep, on the tick's drive command).
        Damper commands until `end_tick` count from t_n, as they would before `step`."""
        t_n = self.t
        self.step()
        self._late_t = t_n

    def end_tick(self) -> None:
        """Close a tick stepped early: the coils get the driver's command at t_n, as `step`
        would have given it (it acts only after a dead time >= dt, beyond the step taken).
        The driver was not fail-safe at t_n (`can_step_early`), so that is its command."""
        t_late = self._late_t
        if t_late is None:
            return
        self._late_t = None
        cmd = self.driver.cmd
        for k, c in enumerate(self.corners):
            self.coils[k].command(t_late, cmd[c])

    def on_drive_cmd(self, values: dict) -> None:
        self.shaker.on_drive(self.t, (values["POST_SETPOINT_FL"], values["POST_SETPOINT_FR"],
                                      values["POST_SETPOINT_RL"], values["POST_SETPOINT_RR"]))

    # ---------------------------------------------------------------- time
    def step(self) -> None:
        """Apply the node logic at t_n and advance the physics to t_{n+1}."""
        t, dt = self.t, self.dt
        cmd = self.driver.update(t)
        self.currents_cmd = cmd
        fb = self._fb4
        pos = self.model.post_state()[0]
        corners = self.corners
        for k, c in enumerate(corners):
            fb[c] = pos[k]
        sp4 = self.shaker.update(t, fb)
        self.setpoints = sp4
        fmr = self.damper.coulomb_force
        f0, f1, sp = [], [], []
        t1 = t + dt
        for k, c in enumerate(corners):
            coil = self.coils[k]
            coil.command(t, cmd[c])
            f0.append(fmr(coil.i))
            f1.append(fmr(coil.advance(t1)))
            sp.append(sp4[c])
        self.model.step(sp, f0, f1)
        self.n += 1
        self.t = self.n * dt

    def currents(self) -> list[float]:
        """True coil currents now, per corner of rig.CORNERS (0 where the model has none) [A]."""
        out = [0.0] * len(CORNERS)
        for k, c in enumerate(self.corners):
            out[c] = self.coils[k].i
        return out

    # ---------------------------------------------------------------- outputs
    def _noise_row(self) -> list[float]:
        """Noise of the next sample for the `_noisy` signals (drawn for all signals, so the
        stream does not depend on which ones are kept)."""
        if not self._noise:
            block = self.rng.standard_normal((_BLOCK, len(self.std))) * self.std
            if len(self._noise_cols) != len(self.std):
                block = block[:, self._noise_cols]
            self._noise = block.tolist()
            self._noise.reverse()
        return self._noise.pop()

    def _cnoise_row(self) -> list[float]:
        if not self._cnoise:
            block = self.rng.standard_normal((_BLOCK, len(CORNERS))) * self.cur_std
            self._cnoise = block.tolist()
            self._cnoise.reverse()
        return self._cnoise.pop()

    def sample_live(self) -> list[float]:
        """The live signals of sample n's model frames (`live_frames`, flattened), with
        sensor noise. SI."""
        vals = self.model.measure_live([coil.i for coil in self.coils], self.live)
        if self.noise_on:
            if self._all_noisy:
                vals = [v + e for v, e in zip(vals, self._noise_row())]
            else:  # a sensor std of 0: that signal stays exact
                for k, e in zip(self._noisy, self._noise_row()):
                    vals[k] += e
        return vals

    def sample_flat(self) -> list[float]:
        """Every signal of sample n's model frames (`model.sample_frames`: DAQ or bench),
        flattened in their order, with sensor noise: `sample_live`, and 0 for the corners the
        model does not have. SI."""
        vals = self.sample_live()
        if len(vals) == len(self.std):
            return vals
        flat = [0.0] * len(self.std)
        for k, v in zip(self.live, vals):
            flat[k] = v
        return flat

    def status_values(self) -> list[tuple[str, list]]:
        """The node status frames due at sample n, as (message, values in the order of
        `sample_signals[message]`): DRV_STATUS every drv_every samples, SHAKER_STATUS and
        DRV_LATCH every shaker_every."""
        out = []
        n = self.n
        if n % self.drv_every == 0:
            out.append(("DRV_STATUS", self.drv_status_values()))
        if n % self.shaker_every == 0 or self._latch_status_due:
            self._latch_status_due = False
            out += self.latch_status_values()
        return out

    def latch_status_values(self) -> list[tuple[str, list]]:
        """SHAKER_STATUS and DRV_LATCH: the nodes' states and latch challenges (also in the
        sample after a RIG_RESET, so `rig reset` need not wait for their cycle)."""
        return [("SHAKER_STATUS", self.shaker.status_values()), ("DRV_LATCH", self.driver.latch_values())]

    def sample_values(self) -> list[tuple[str, list]]:
        """Frames of sample n in send order, each as (message, values in the order of
        `sample_signals[message]`): the DAQ (or bench) frames (`sample_flat`), then the
        status frames due (`status_values`). Values SI."""
        vals = self.sample_flat()
        return [(name, vals[a:b]) for name, a, b in self._frame_slices] + self.status_values()

    def sample(self) -> list[tuple[str, dict]]:
        """`sample_values` with each frame's values as a {signal: value} dict."""
        sigs = self.sample_signals
        return [(name, dict(zip(sigs[name], vals))) for name, vals in self.sample_values()]

    def drv_status_values(self) -> list:
        """DRV_STATUS values in the order of `sample_signals['DRV_STATUS']`."""
        cur = self.currents()
        if self.noise_on:
            cur = [max(0.0, c + e) for c, e in zip(cur, self._cnoise_row())]  # std 0 off-model
        d = self.driver
        return [cur[0], cur[1], cur[2], cur[3], int(d.watchdog), 0, int(d.failsafe)]

    def drv_status(self) -> dict:
        return dict(zip(self.sample_signals["DRV_STATUS"], self.drv_status_values()))
