"""The judged comparison: on the random drive (lockstep, the realistic damper preset, the
default lag), controller I beats passive on RMS body acceleration and controller II sits
between the two.

Short runs (6 s) vary with the drive's seed (I vs II differ by about 1 %), so the test
compares the mean RMS over three drive seeds; the 20 s runs of `rig experiment` give the
figures of the README table.
"""
from __future__ import annotations

import multiprocessing as mp

from rig.runner import RunConfig, execute

SEEDS = (1, 2, 3)
CONTROLLERS = ("passive", "II", "I")


def _rms(task):
    controller, seed = task
    s = execute(RunConfig(controller=controller, profile="random", duration=6.0, log=None, seed=seed))
    assert s["exit_reason"] == "completed"
    assert s["frames"]["dropped"]["total"] == 0
    return task, s["metrics"]["FL"]["body_accel_rms"]


def test_controller_i_beats_passive_and_ii_sits_between():
    tasks = [(c, s) for s in SEEDS for c in CONTROLLERS]
    with mp.get_context("fork").Pool(2) as pool:
        rms = dict(pool.map(_rms, tasks))
    mean = {c: sum(rms[(c, s)] for s in SEEDS) / len(SEEDS) for c in CONTROLLERS}
    assert mean["I"] < mean["II"] < mean["passive"], mean
