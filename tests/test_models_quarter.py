"""Quarter car of eq. 4.34 against hand-derived entries and its natural frequencies."""
import numpy as np
import pytest

from controllers.models import quarter_car
from controllers.params import QuarterCarParams


def test_entries_match_hand_derivation():
    p = QuarterCarParams()
    m = quarter_car(p, cs=1317.0)
    assert m.A[3, 0] == pytest.approx(p.kt / p.m1)
    assert m.A[3, 1] == pytest.approx(-p.ks / p.m1 - p.kt / p.m1 - p.ks / p.m2)
    assert m.B[3, 0] == pytest.approx(-1 / p.m2 - 1 / p.m1)
    # D1 must agree with B: body acceleration row of C x + D1 u equals A[2] x + B[2] u
    np.testing.assert_allclose(m.C[0], m.A[2])
    assert m.D1[0, 0] == pytest.approx(m.B[2, 0])


def test_natural_frequencies_body_and_wheel_hop():
    m = quarter_car(cs=0.0)
    freqs = np.sort(np.abs(np.linalg.eigvals(m.A))) / (2 * np.pi)
    assert freqs[0] == pytest.approx(1.2, abs=0.05)
    assert freqs[-1] == pytest.approx(11.1, abs=0.3)


def test_chapter_surface_gives_gb_near_one_and_large_ge():
    m = quarter_car()
    G = np.array([14.28, -1.25, 0.0, -35.6])
    assert (G @ m.B).item() == pytest.approx(1.0, abs=0.01)
    assert (G @ m.E).item() / (G @ m.B).item() == pytest.approx(160e3, rel=0.01)
