"""References: their derivatives are consistent and they end where the paper's do."""

import math

import numpy as np
import pytest

from fjmpc_lab.engine.references import Chirp, Septic, Sine, Step, make_reference
from fjmpc_lab.errors import ParameterError


@pytest.mark.parametrize("ref", [Septic(), Chirp(), Sine(frequency=2.0)])
def test_derivatives_match_finite_differences(ref):
    """q̇_d and q̈_d are the time derivatives of q_d."""
    t = np.linspace(0.0, ref.duration, 20001)
    r = ref.evaluate(t)
    h = t[1] - t[0]
    dq_num = np.gradient(r[:, 0], h)
    ddq_num = np.gradient(r[:, 1], h)
    scale = np.max(np.abs(r[:, 2])) + 1e-12
    assert np.max(np.abs(dq_num - r[:, 1])[2:-2]) < 1e-3 * (np.max(np.abs(r[:, 1])) + 1e-12)
    assert np.max(np.abs(ddq_num - r[:, 2])[2:-2]) < 1e-3 * scale


def test_septic_is_rest_to_rest_from_zero_to_amplitude():
    """The septic trajectory goes 0 → 0.26 rad with zero velocity and acceleration at both ends."""
    ref = Septic()
    r = ref.evaluate(np.array([0.0, ref.t0, ref.t0 + ref.T, ref.duration]))
    np.testing.assert_allclose(r[:, 0], [0, 0, 0.26, 0.26], atol=1e-15)
    np.testing.assert_allclose(r[:, 1:], 0.0, atol=1e-12)


def test_chirp_sweeps_zero_to_four_hertz_in_twenty_seconds():
    """Zero crossings of the chirp come ever faster, reaching 4 Hz at t = 20 s."""
    ref = Chirp()
    t = np.arange(0, 20.0, 1e-4)
    q = ref.evaluate(t)[:, 0]
    cross = t[1:][np.diff(np.sign(q)) != 0]
    half_periods = np.diff(cross)[-5:]
    t_mid = 0.5 * (cross[-6] + cross[-1])
    assert 1 / (2 * np.mean(half_periods)) == pytest.approx(4.0 * t_mid / 20.0, rel=1e-3)
    assert t_mid > 19.5
    assert ref.evaluate(np.array([0.0]))[0, :2].tolist() == [0.0, 0.0]  # starts at rest


def test_step_and_bad_names():
    """A step jumps at t0; unknown references and fields are refused by name."""
    r = Step(amplitude=0.3, t0=0.5).evaluate(np.array([0.49, 0.5]))
    assert r[:, 0].tolist() == [0.0, 0.3]
    with pytest.raises(ParameterError, match="'reference'"):
        make_reference("square")
    with pytest.raises(ParameterError, match="amplitude"):
        make_reference("step", amplitude=math.nan)
    with pytest.raises(ParameterError, match="chirp.omega"):
        make_reference("chirp", omega=1.0)
