"""The lab's Interaction folder (issue 22, Sec. IV-C): a push, a wall and MPC-fast's observer
in a running session, checked against the headless runs and the law's stiffness."""

from __future__ import annotations

import pytest

from fjmpc_lab.analysis.interaction import asked_settings, push_stiffness
from fjmpc_lab.app.views.plots import asked_stiffness
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.environment import Push, Wall
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.session.lab_session import LabSession


def _holding(controller: str) -> LabSession:
    s = LabSession(controller, "hold")
    s.step(200)
    return s


def test_a_push_in_the_lab_shows_the_stiffness_of_the_law() -> None:
    """SP held at q_d = 0 and pushed with 10 N·m from the Interaction folder: at rest the link
    yields by τ_push/K_q, K_q the stiffness the plot's line is drawn with."""
    s = _holding("sp")
    s.set_value("tau_push", 10.0)
    s.set_value("push", True)
    d = s.runner.disturbance
    assert isinstance(d, Push) and (d.tau_push, d.t_push) == (10.0, pytest.approx(0.2))
    s.step(3000)
    K = asked_stiffness(s)
    assert K == pytest.approx(s.controller.law.K_q)
    assert 10.0 / s.runner.x[0] == pytest.approx(K, rel=1e-3)
    s.set_value("push", False)  # let go: the push ends now, and the link returns
    d = s.runner.disturbance
    assert isinstance(d, Push) and d.t_release == pytest.approx(s.t)
    s.step(3000)
    assert abs(s.runner.x[0]) < 1e-4


def test_the_lab_and_the_headless_run_agree_on_mpc_fasts_stiffness() -> None:
    """MPC-fast with K_O set in the lab (the observed variant) shows what ``reproduce
    interaction`` measures headless for the same ask."""
    from fjmpc_lab.analysis.interaction import CASES

    case = next(c for c in CASES if c.label == "MPC-fast, τ_ext observer")
    asked = asked_settings(case, 150.0)
    assert asked is not None
    s = LabSession("mpc-fast", "hold")
    for name, value in (("K_O", 50.0), ("omega_n", round(asked["omega_n"], 2)), ("zeta", 1.0)):
        s.set_value(name, value)
    from fjmpc_lab.runs.batch import law_for

    assert type(s.controller).__name__ == "MPCFastObserved"
    assert not law_for([s.controller]).vectorised  # batched with others, it steps through its own compute
    s.step(500)
    s.set_value("push", True)
    s.step(3000)
    K = asked_stiffness(s)
    assert K is not None and 10.0 / s.runner.x[0] == pytest.approx(K, rel=1e-3)
    assert K == pytest.approx(push_stiffness(case, "ideal", 150.0), rel=2e-3)  # ω_n rounded to 0.01


def test_one_thing_acts_on_the_link_at_a_time() -> None:
    s = _holding("sp")
    s.set_value("wall", True)
    assert s.runner.disturbance == Wall(q_wall=0.2, k_wall=1e4) and s.batch_key() is None
    s.set_value("q_wall", 0.3)
    assert s.runner.disturbance == Wall(q_wall=0.3, k_wall=1e4)
    s.set_value("push", True)  # the push replaces the wall
    assert isinstance(s.runner.disturbance, Push) and s.value("wall") is False
    s.release_pendulum()  # the pendulum replaces the push
    assert isinstance(s.runner.disturbance, PendulumImpact) and s.value("push") is False
    s.set_value("wall", True)
    s.set_value("wall", False)
    assert s.runner.disturbance is None


def test_the_wall_stops_the_link() -> None:
    """The septic to 0.26 rad through a wall at 0.2 rad: the link stays within k_wall's give."""
    s = LabSession("sp", "septic")
    s.set_value("wall", True)
    s.step(2500)
    assert s.stop_event is None and 0.19 < s.runner.x[0] < 0.2 + 20.0 / 1e4


@pytest.mark.parametrize(
    ("name", "value"),
    [("q_wall", 0.0), ("q_wall", float("nan")), ("k_wall", 1e9), ("tau_push", 1e6), ("push", "yes"), ("K_O", -5.0)],
)
def test_bad_interaction_values_are_refused_and_the_run_goes_on(name: str, value: object) -> None:
    s = _holding("mpc-fast")
    before = (s.runner.disturbance, s.value(name))
    with pytest.raises(ParameterError) as e:
        s.set_value(name, value)
    assert e.value.name == name and "\n" not in str(e.value)
    assert (s.runner.disturbance, s.value(name)) == before
    assert s.step(10) == 10


def test_a_ticked_push_or_wall_stays_through_a_reset() -> None:
    """Reset starts over at rest with the Interaction folder as it shows: the wall still stands,
    a push pushes again from t = 0 (what a lesson step's Run relies on); a pendulum does not stay."""
    s = _holding("sp")
    s.set_value("wall", True)
    s.reset()
    assert s.runner.disturbance == Wall(q_wall=0.2, k_wall=1e4)
    s.set_value("push", True)
    s.step(100)
    s.reset()
    assert s.runner.disturbance == Push(tau_push=10.0, t_push=0.0) and s.t == 0.0
    s.set_value("push", False)
    s.release_pendulum()
    s.reset()
    assert s.runner.disturbance is None


def test_the_torque_stop_and_the_sticking_gear_are_lab_controls() -> None:
    """The Run folder's τ_stop (shown as the drive's τ_max until set) and the Hardware folder's
    plant.stiction: applied to the running loop, saved with the parameters, refused in one line
    where they cannot be (stiction without Coulomb friction, or beside the wall)."""
    s = _holding("sp")
    assert s.value("tau_stop") == 100.0 and s.runner.safety.tau_stop is None
    s.set_value("tau_stop", 50.0)
    assert s.runner.safety.tau_stop == 50.0 and s.scenario.safety.tau_stop == 50.0
    t = LabSession()
    t.load_json(s.to_json())
    assert t.runner.safety.tau_stop == 50.0
    with pytest.raises(ParameterError, match="plant.stiction"):
        s.set_value("plant.stiction", True)  # no Coulomb level yet
    s.set_value("plant.coulomb", 2.0)
    s.set_value("plant.stiction", True)
    assert s.runner.plant.friction is not None and s.batch_key() is None
    with pytest.raises(ParameterError) as e:
        s.set_value("wall", True)
    assert e.value.name == "wall" and s.runner.disturbance is None
    s.set_value("plant.stiction", False)
    s.set_value("wall", True)
    with pytest.raises(ParameterError) as e:
        s.set_value("plant.stiction", True)
    assert e.value.name == "plant.stiction" and s.runner.plant.friction is None
    assert s.step(100) == 100
