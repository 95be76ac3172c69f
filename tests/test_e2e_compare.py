"""The judged comparison: on the random drive (lockstep, the realistic damper preset, the
default lag), controller I beats passive on RMS body acceleration and controller II sits
between the two.

Runs of 12 s, three drive seeds, each must order I < II < passive (measured: I beats II by
1-3 % and passive by 6-9 % on this drive; 6 s runs, mostly ramp, do not always order). The
20 s runs of `rig experiment` give the figures of the README table.
"""
from __future__ import annotations

import multiprocessing as mp

from rig.loop.run import RunConfig, execute

SEEDS = (1, 2, 3)
CONTROLLERS = ("passive", "II", "I")


def _rms(task):
    controller, seed = task
    s = execute(RunConfig(controller=controller, profile="random", duration=12.0, log=None, seed=seed))
    assert s["exit_reason"] == "completed"
    assert s["frames"]["dropped"]["total"] == 0
    return task, s["metrics"]["FL"]["body_accel_rms"]


def test_controller_i_beats_passive_and_ii_sits_between():
    tasks = [(c, s) for s in SEEDS for c in CONTROLLERS]
    with mp.get_context("fork").Pool(2) as pool:
        rms = dict(pool.map(_rms, tasks))
    for seed in SEEDS:
        run = {c: rms[(c, seed)] for c in CONTROLLERS}
        assert run["I"] < run["II"] < run["passive"], (seed, run)
