"""The loop's latency histogram (rig.loop.shell.LatencyHistogram): constant memory, and its
p50/p99 within one bin of the exact order statistic the summary used to sort for."""
import math

import numpy as np
import pytest

from rig.loop.shell import LatencyHistogram


def exact(xs: np.ndarray, p: float) -> float:
    xs = np.sort(xs)
    return float(xs[min(len(xs) - 1, max(0, math.ceil(p * len(xs)) - 1))])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_quantiles_within_a_bin_of_the_exact_order_statistic(seed):
    rng = np.random.default_rng(seed)
    fine = 80e-6 + rng.exponential(40e-6, 20_000)            # the loop's usual 0.1 ms
    stalls = rng.uniform(0.012, 0.4, 300)                     # tens to hundreds of ms
    xs = np.concatenate([fine, stalls])
    rng.shuffle(xs)
    h = LatencyHistogram()
    for x in xs:
        h.add(float(x))
    assert len(h) == len(xs)
    for p in (0.5, 0.9, 0.99):
        e = exact(xs, p)
        step = h.FINE_S if e < 0.01 else h.COARSE_S
        assert e - step <= h.quantile(p) <= e, (p, e, h.quantile(p))
    s = h.summary()
    assert s["max_us"] == round(float(xs.max()) * 1e6, 1) and s["n"] == len(xs)
    assert abs(s["p50_us"] - exact(xs, 0.5) * 1e6) <= 0.11


def test_memory_is_constant_and_extremes_are_kept():
    h = LatencyHistogram()
    size = len(h.counts)
    for x in (0.0, -1e-6, 5.0, 1e-3):  # negative clock step counts as 0; beyond 1 s: the last bin
        h.add(x)
    assert len(h.counts) == size and h.n == 4
    assert h.summary()["max_us"] == 5e6
    assert h.quantile(1.0) == pytest.approx(h._edge_s(size - 1))
    assert h.quantile(0.25) == 0.0
    assert LatencyHistogram().summary() == {"p50_us": None, "p99_us": None, "max_us": None, "n": 0}
