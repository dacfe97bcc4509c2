"""Unit tests of core/payload/: the slot manager's decisions without ROS (paper Sec. IV)."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ductopus_ros.core.payload.attachment import hold_margin_n, load_torque_frd
from ductopus_ros.core.payload.slot_manager import SlotManager
from ductopus_ros.core.payload.slot_params import SlotManagerParams
from ductopus_ros.core.payload.slot_state import Level, LoadStatus, MagnetPhase, SlotRecord
from ductopus_ros.core.payload.state_file import StateFileError, default_state_file, load_state, save_state
from ductopus_ros.core.payload.torque_steps import EsoSample
from ductopus_ros.core.util import params as P

CONFIG = Path(__file__).resolve().parents[1] / "config"
G = 9.81
RELEASE, MAGNETISE = 0, 1


def make(vehicle: P.VehicleParams | None = None, board=(0.0,) * 8, **kw) -> SlotManager:
    m = SlotManager(vehicle or P.VehicleParams(), SlotManagerParams(**kw))
    m.adopt(0.0, board=board)
    return m


def strong_magnets() -> P.VehicleParams:
    """Magnets four times as strong, so that only the balance check limits a load."""
    v = P.VehicleParams()
    return dataclasses.replace(v, magnet=dataclasses.replace(v.magnet, force_full_duty_n=7.0))


# ---- the paper's numbers ----------------------------------------------------------------------

def test_hold_capacity_is_60g_single_and_110g_paired_from_the_hold_model():
    m = make()
    assert m.capacity_kg(1) == pytest.approx(0.060, abs=0.001)
    assert m.capacity_kg(2) == pytest.approx(0.110, abs=0.001)
    # At the capacity the hold model's friction margin is zero (eq. 5).
    assert hold_margin_n(m.capacity_kg(1), [1.0], m.vehicle.magnet, m.geometry) == pytest.approx(0, abs=1e-9)
    view = m.view(1.0)
    assert all(s.capacity_kg == pytest.approx(0.060, abs=0.001) for s in view.slots)


def test_unilateral_capacity_is_70g_from_c_mdelta_and_0p12_n_m():
    v = P.VehicleParams()
    assert v.vane.c_m_delta * v.vane.deflection_max == pytest.approx(0.12, abs=0.0005)
    m = make(strong_magnets(), max_vane_authority_fraction=1.0)
    assert m.unilateral_limit_kg() == pytest.approx(0.070, abs=0.001)
    # The balance check itself: 69 g on the nose passes, 71 g is refused by the vane limit.
    ok = m.request(1, MAGNETISE, 0.069)
    assert ok.success, ok.message
    assert ok.predicted_vane_authority_used == pytest.approx(0.069 / 0.0699, abs=0.01)
    m.request(1, RELEASE)
    no = m.request(1, MAGNETISE, 0.071)
    assert not no.success
    assert "vane authority" in no.message and "pitch" in no.message
    assert no.predicted_vane_authority_used == pytest.approx(1.015, abs=0.01)


def test_symmetric_loads_pass_where_the_same_total_on_one_side_is_refused():
    # 4 x 50 g round the duct: every step stays within 80 % of the vane authority, the end
    # state needs no vane torque at all.
    sym = make()
    for k in (1, 3, 5, 7):
        r = sym.request(k, MAGNETISE, 0.050)
        assert r.success, r.message
        assert r.predicted_vane_authority_used <= 0.8
    assert sym.view(1.0).total_load_kg == pytest.approx(0.200)
    assert sym.view(1.0).vane_authority_used == pytest.approx(0.0, abs=1e-9)
    # The same loads on one side: the second is refused by the balance check, with a reason.
    one = make()
    assert one.request(2, MAGNETISE, 0.050).success
    r = one.request(3, MAGNETISE, 0.050)
    assert not r.success
    # 50 g * g * 0.175 m * (1 + cos 45 deg) = 0.147 N m of roll: 122 % of 0.12 N m, limit 80 %.
    assert "0.147 N m of roll torque, 122 % of the 0.120 N m vane authority (limit 80 %" in r.message
    assert "0.051 N m over" in r.message
    assert r.suggested_slot == 6 and "slot 6 balances best" in r.message
    # Two 100 g loads on pairs of magnets: opposite pairs balance; the first alone does not
    # (0.1 kg * g * 0.175 m * cos^2(22.5 deg) = 0.147 N m of pitch, 122 %).
    pair = make()
    r1 = pair.request(1, MAGNETISE, 0.100, paired_slot=2)
    assert not r1.success and "0.147 N m of pitch torque, 122 %" in r1.message
    # every free pair is as bad on an empty vehicle (midpoints at 22.5 + k 45 deg): the first wins
    assert r1.suggested_slot == 3 and "slots 3 and 4 balance best (122 % after)" in r1.message
    forced = make(max_vane_authority_fraction=1.0)
    assert forced.request(1, MAGNETISE, 0.100, paired_slot=2, force=True).success
    r2 = forced.request(5, MAGNETISE, 0.100, paired_slot=6)
    assert r2.success and r2.predicted_vane_authority_used == pytest.approx(0.0, abs=1e-9)


def test_load_torque_is_r_cross_mg_summed_as_vectors():
    m = make()
    m.request(1, MAGNETISE, 0.025)
    m.request(3, MAGNETISE, 0.045)
    tau = np.array(m.view(1.0).load_torque_n_m)
    # Slot 1 (nose) pitches nose-down (-y torque); slot 3 (left, -y) rolls left (-x torque).
    assert tau[1] == pytest.approx(-0.025 * G * 0.175, rel=1e-9)
    assert tau[0] == pytest.approx(-0.045 * G * 0.175, rel=1e-9)
    assert m.view(1.0).vane_authority_used == pytest.approx(0.045 * G * 0.175 / 0.12, rel=1e-3)


# ---- refusals -----------------------------------------------------------------------------------

def test_80g_single_slot_is_refused_naming_slot_limit_and_excess():
    m = make()
    r = m.request(1, MAGNETISE, 0.080)
    assert not r.success
    assert "slot 1 holds at most 60.0 g" in r.message
    assert "20.0 g over" in r.message
    assert "adjacent slot 2 or 8" in r.message
    assert not m.slot(1).on
    forced = m.request(1, MAGNETISE, 0.080, force=True)
    assert forced.success and "FORCED" in forced.message
    # A forced overload never drops to the (too weak) hold duty.
    assert m.duty(m.slot(1), 10.0) == m.params.pull_in_duty


@pytest.mark.parametrize("slot,action,mass,paired,needle", [
    (0, MAGNETISE, 0.0, 0, "slot 0 does not exist"),
    (9, MAGNETISE, 0.0, 0, "slot 9 does not exist: slots are numbered 1..8"),
    (1, MAGNETISE, math.nan, 0, "not a mass"),
    (1, MAGNETISE, -0.01, 0, "not a mass"),
    (1, MAGNETISE, math.inf, 0, "not a mass"),
    (1, MAGNETISE, 0.02, 3, "slots 1 and 3 are not adjacent"),
    (1, MAGNETISE, 0.02, 1, "not adjacent"),
    (1, MAGNETISE, 0.02, 12, "slot 12 does not exist"),
    (1, 7, 0.0, 0, "action 7 is unknown"),
    (4, RELEASE, 0.0, 0, "slot 4 is not magnetised: nothing to release"),
    (11, RELEASE, 0.0, 0, "slot 11 does not exist"),
])
def test_bad_requests_get_a_clear_refusal_even_when_forced(slot, action, mass, paired, needle):
    m = make()
    for force in (False, True):
        r = m.request(slot, action, mass, paired, force)
        assert not r.success
        assert needle in r.message, r.message
    assert not any(s.on for s in m.slots)


def test_magnetising_a_held_slot_is_refused_and_names_a_free_slot():
    m = make()
    assert m.request(2, MAGNETISE, 0.030).success
    r = m.request(2, MAGNETISE, 0.030)
    assert not r.success and "slot 2 is already magnetised and expects a 30.0 g load" in r.message
    assert r.suggested_slot == 6 and "free slot 6" in r.message
    # An empty magnetised slot may be re-declared.
    assert m.request(4, MAGNETISE, 0.0).success
    r2 = m.request(4, MAGNETISE, 0.020)
    assert r2.success and m.slot(4).declared_mass_kg == pytest.approx(0.020)


def test_requests_before_adoption_are_refused():
    m = SlotManager(P.VehicleParams(), SlotManagerParams())
    r = m.request(1, MAGNETISE, 0.02)
    assert not r.success and "still adopting" in r.message
    assert not m.release_all(0.0).success


def test_release_that_would_unbalance_the_rest_is_refused_unless_forced():
    m = make()
    for k in (2, 6, 3, 7):  # 40 g each, balanced in pairs of opposite slots
        assert m.request(k, MAGNETISE, 0.040).success
    assert m.request(7, RELEASE).success  # leaves 2, 3, 6: 57 % roll
    r = m.request(6, RELEASE)  # would leave 2 and 3: 98 %
    assert not r.success and "unbalanced" in r.message and "98 %" in r.message
    assert "release_all" in r.message and m.slot(6).on
    assert m.request(6, RELEASE, force=True).success
    # release_all takes everything off at once: always allowed.
    ra = m.release_all(1.0)
    assert ra.success and ra.message == "released slots 2, 3 (80.0 g of known loads)"
    assert m.duties(2.0) == (0.0,) * 8
    assert m.release_all(3.0).message == "no slot was magnetised: nothing to release"


def test_releasing_one_slot_of_a_pair_releases_the_shared_load():
    m = make()
    assert m.request(2, MAGNETISE, 0.090, paired_slot=3, force=True).success
    assert m.slot(2).paired_slot == 3 and m.slot(3).paired_slot == 2
    assert m.view(0.0).total_load_kg == pytest.approx(0.090)  # counted once
    r = m.request(3, RELEASE)
    assert r.success and "slots 2 and 3" in r.message
    assert not m.slot(2).on and not m.slot(3).on


def test_suggestion_is_the_free_slot_that_best_balances():
    m = make()
    # Nothing loaded: a diagonal slot splits its torque over roll and pitch (worst axis 71 %).
    assert m.view(0.0).suggested_slot == 2
    m.request(1, MAGNETISE, 0.025)
    assert m.view(0.0).suggested_slot == 5
    m.request(5, MAGNETISE, 0.025)
    m.request(3, MAGNETISE, 0.045)
    assert m.view(0.0).suggested_slot == 7
    assert m.suggest_slot(0.045) == 7
    for k in (2, 4, 6, 7, 8):
        m.request(k, MAGNETISE, 0.0)
    assert m.view(0.0).suggested_slot == 0  # none free


# ---- hit and hold -------------------------------------------------------------------------------

def test_hit_and_hold_full_duty_for_pull_in_time_then_hold_duty_then_zero_on_release():
    m = make(pull_in_duty=1.0, hold_duty=0.6, pull_in_time_s=0.3)
    assert m.capacity_kg(1) == pytest.approx(0.036, abs=0.001)  # capacity scales with hold duty
    m.request(2, MAGNETISE, 0.020, now_s=10.0)
    s = m.slot(2)
    assert m.duty(s, 10.0) == 1.0 and m.phase(s, 10.29) == MagnetPhase.PULL_IN
    assert m.duty(s, 10.31) == pytest.approx(0.6) and m.phase(s, 10.31) == MagnetPhase.HOLD
    assert m.duties(11.0) == (0.0, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    m.request(2, RELEASE, now_s=12.0)
    assert m.duties(12.0) == (0.0,) * 8 and m.phase(s, 12.0) == MagnetPhase.OFF


def test_hold_duty_above_pull_in_duty_is_a_parameter_error():
    with pytest.raises(P.ParameterError, match="hold_duty = 0.9: expected <= pull_in_duty = 0.5"):
        SlotManagerParams(pull_in_duty=0.5, hold_duty=0.9)


# ---- estimation from the ESO disturbance torque ------------------------------------------------

class EsoSignal:
    """200 Hz ESO disturbance torque: a base torque, load steps that the ESO follows with a
    first-order lag (time constant ``lag_s``), and white noise."""

    def __init__(self, seed: int = 1, noise_n_m: float = 0.004, lag_s: float = 0.08,
                 base=(0.004, -0.006)) -> None:
        self.rng = np.random.default_rng(seed)
        self.noise = noise_n_m
        self.lag = lag_s
        self.t = 0.0
        self.target = np.array(base, float)
        self.tau = self.target.copy()

    def add(self, mass_kg: float, slots) -> None:
        self.target = self.target + load_torque_frd(mass_kg, slots, P.SlotParams())[:2]

    def run(self, m: SlotManager, seconds: float, armed: bool = True, nan_every: int = 0):
        changed_at = []
        for i in range(int(round(seconds * 200))):
            self.t += 0.005
            self.tau += (self.target - self.tau) * (1 - math.exp(-0.005 / self.lag))
            v = self.tau + self.rng.normal(0.0, self.noise, 2)
            if nan_every and i % nan_every == 0:
                v = np.array([math.nan, v[1]])
            if m.on_eso(EsoSample(self.t, armed, (v[0], v[1], 0.0)), self.t):
                changed_at.append(self.t)
        return changed_at


def test_estimates_25g_on_slot_1_within_10_percent_in_under_2s():
    m = make()
    m.request(1, MAGNETISE, 0.0)
    sig = EsoSignal()
    sig.run(m, 2.0)
    assert m.slot(1).load == LoadStatus.NONE
    t0 = sig.t
    sig.add(0.025, (1,))
    changed = sig.run(m, 3.0)
    assert changed, "no load seen"
    assert changed[0] - t0 < 2.0
    s = m.slot(1)
    assert s.load == LoadStatus.ATTACHED
    assert s.estimated_mass_kg == pytest.approx(0.025, rel=0.10)
    assert m.view(sig.t).estimated_disturbance_mass_kg == pytest.approx(0.025, rel=0.10)
    assert "slot 1" in m.last_event


@pytest.mark.parametrize("slot,mass", [(2, 0.035), (3, 0.045), (4, 0.065), (6, 0.030), (8, 0.050)])
def test_estimated_slot_follows_the_torque_direction(slot, mass):
    m = make(strong_magnets(), max_vane_authority_fraction=1.0)
    for k in range(1, 9):  # every slot magnetised: the direction alone must pick the right one
        assert m.request(k, MAGNETISE, 0.0).success
    sig = EsoSignal(seed=slot)
    sig.run(m, 1.5)
    sig.add(mass, (slot,))
    sig.run(m, 3.0)
    attached = [s.number for s in m.slots if s.load == LoadStatus.ATTACHED]
    assert attached == [slot]
    assert m.slot(slot).estimated_mass_kg == pytest.approx(mass, rel=0.10)


def test_paired_load_is_estimated_on_both_slots():
    m = make()
    m.request(2, MAGNETISE, 0.090, paired_slot=3, force=True)
    m.request(6, MAGNETISE, 0.090, paired_slot=7, force=True)
    sig = EsoSignal(seed=3)
    sig.run(m, 1.5)
    sig.add(0.090, (2, 3))
    sig.run(m, 3.0)
    assert m.slot(2).load == m.slot(3).load == LoadStatus.ATTACHED
    assert m.slot(6).load == LoadStatus.EXPECTED
    assert m.slot(2).estimated_mass_kg == pytest.approx(0.090, rel=0.10)


def test_unexpected_drop_while_magnet_on_is_detected_and_the_magnet_stays_on():
    m = make()
    m.request(3, MAGNETISE, 0.045)
    sig = EsoSignal(seed=4)
    sig.run(m, 1.5)
    sig.add(0.045, (3,))
    sig.run(m, 3.0)
    assert m.slot(3).load == LoadStatus.ATTACHED
    m.drain_events()
    sig.add(-0.045, (3,))  # the load slips off
    sig.run(m, 3.0)
    s = m.slot(3)
    assert s.load == LoadStatus.DROPPED and s.on
    assert m.duty(s, sig.t) > 0.0
    assert "UNEXPECTED DROP on slot 3" in m.last_event
    level, text = m.health()
    assert level == Level.WARN and "slot 3" in text
    assert any(e.level == Level.WARN and "DROP" in e.text for e in m.drain_events())
    assert m.view(sig.t).total_load_kg == 0.0


def test_requested_release_is_confirmed_not_reported_as_a_drop():
    m = make()
    m.request(5, MAGNETISE, 0.035)
    sig = EsoSignal(seed=5)
    sig.run(m, 1.5)
    sig.add(0.035, (5,))
    sig.run(m, 3.0)
    m.request(5, RELEASE, now_s=sig.t)
    sig.add(-0.035, (5,))
    sig.run(m, 2.0)
    assert m.slot(5).load == LoadStatus.NONE
    assert "ESO confirms the released 35.0 g load left slot 5" in m.last_event
    assert not m.warnings


def test_undeclared_load_above_capacity_or_balance_is_warned_about():
    m = make()
    m.request(3, MAGNETISE, 0.0)
    sig = EsoSignal(seed=10)
    sig.run(m, 1.5)
    sig.add(0.075, (3,))  # a person hangs 75 g on one magnet (the sim would drop it; here: seen)
    sig.run(m, 3.0)
    events = [e for e in m.drain_events() if "load attached on slot 3" in e.text]
    assert events and events[-1].level == Level.WARN
    assert "ABOVE the 60.0 g hold capacity" in events[-1].text
    assert "% of the vane authority (limit 80 %)" in events[-1].text
    # The known mass is now above the hold-duty capacity: the magnet stays at pull-in duty.
    assert m.duty(m.slot(3), sig.t) == m.params.pull_in_duty
    summary = m.slot_summary(sig.t)
    assert summary["slot3"].startswith("HOLD, ATTACHED, duty 1.00, estimated 7")
    assert summary["slot1"] == "OFF, NONE, duty 0.00"


def test_step_on_a_slot_that_is_not_magnetised_is_not_attributed():
    m = make()
    m.request(1, MAGNETISE, 0.0)
    sig = EsoSignal(seed=6)
    sig.run(m, 1.5)
    sig.add(0.040, (5,))  # something pulls on the tail; slot 5 is off
    sig.run(m, 3.0)
    assert m.slot(1).load == LoadStatus.NONE
    assert "unexplained disturbance step" in m.last_event and "nearest slot 5" in m.last_event


def test_noise_and_slow_drift_give_no_detection_in_60s():
    m = make()
    m.request(1, MAGNETISE, 0.0)
    sig = EsoSignal(seed=7, noise_n_m=0.008)
    changed = []
    for _ in range(60):
        sig.target = sig.target + np.array([0.0002, -0.0001])  # 0.2 mN m per second drift
        changed += sig.run(m, 1.0)
    assert changed == []
    assert m.slot(1).load == LoadStatus.NONE


def test_estimator_is_off_while_disarmed_and_drops_nan_samples():
    m = make()
    m.request(1, MAGNETISE, 0.0)
    sig = EsoSignal(seed=8)
    sig.add(0.025, (1,))
    assert sig.run(m, 3.0, armed=False) == []
    assert not m.estimator_active
    sig.run(m, 1.0, nan_every=10)
    assert m.eso_samples_rejected == 20
    assert m.slot(1).load == LoadStatus.NONE  # the load was there before the baseline


def test_filter_time_constant_sets_the_detection_delay():
    delays = {}
    for tc in (0.05, 0.3):
        m = make(eso_filter_time_constant_s=tc)
        m.request(1, MAGNETISE, 0.0)
        sig = EsoSignal(seed=9, noise_n_m=0.002)
        sig.run(m, 2.0)
        t0 = sig.t
        sig.add(0.030, (1,))
        changed = sig.run(m, 4.0)
        delays[tc] = changed[0] - t0
        assert m.slot(1).estimated_mass_kg == pytest.approx(0.030, rel=0.1)
    assert delays[0.05] < delays[0.3]
    assert delays[0.3] < 0.08 + 4.6 * 0.3 + 0.4 + 0.1


# ---- adoption and the board ----------------------------------------------------------------------

def test_adoption_board_is_truth_for_on_off_details_from_previous_state():
    m = SlotManager(P.VehicleParams(), SlotManagerParams())
    prev = [SlotRecord(1, True, int(LoadStatus.ATTACHED), 0.025, 0.026, 0),
            SlotRecord(2, True, int(LoadStatus.ATTACHED), 0.09, math.nan, 3),
            SlotRecord(3, True, int(LoadStatus.ATTACHED), 0.09, math.nan, 2),
            SlotRecord(6, True, int(LoadStatus.EXPECTED), 0.03, math.nan, 0)]
    board = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # slot 6 is OFF on the board
    text = m.adopt(5.0, board=board, previous=prev)
    assert [s.number for s in m.slots if s.on] == [1, 2, 3]
    assert m.slot(1).declared_mass_kg == 0.025 and m.slot(1).estimated_mass_kg == 0.026
    assert m.slot(2).paired_slot == 3 and m.slot(3).paired_slot == 2
    assert "slot 6" in text and "board wins" in text
    assert m.magnet_output_allowed()
    assert m.duties(5.0)[:3] == (1.0, 1.0, 1.0)


def test_adoption_without_board_keeps_what_the_state_file_says_on():
    m = SlotManager(P.VehicleParams(), SlotManagerParams(hold_duty=0.8))
    saved = [SlotRecord(k, k == 4, int(LoadStatus.ATTACHED) if k == 4 else 0,
                          0.03 if k == 4 else math.nan) for k in range(1, 9)]
    m.adopt(0.0, saved=saved, reason="adoption timeout")
    assert m.slot(4).on and m.slot(4).load == LoadStatus.ATTACHED
    # Adopted magnets restart at pull-in duty: the hold force never goes down.
    assert m.duties(0.0)[3] == 1.0 and m.duties(1.0)[3] == 0.8
    assert m.magnet_output_allowed()


def test_nothing_known_means_nothing_published_until_a_request():
    m = SlotManager(P.VehicleParams(), SlotManagerParams())
    assert not m.magnet_output_allowed()
    m.adopt(5.0, reason="adoption timeout")
    assert not m.magnet_output_allowed()
    # A late board report that slot 7 is ON is adopted, not switched off.
    m.on_board([math.nan] * 6 + [1.0, math.nan], True, 6.0)
    assert m.slot(7).on and not m.magnet_output_allowed()
    m.on_board([0.0] * 6 + [1.0, 0.0], True, 6.1)
    assert m.magnet_output_allowed() and m.duties(6.1)[6] == 1.0


def test_board_that_keeps_reporting_off_marks_fault_and_link_loss_changes_nothing():
    m = make(board_confirm_timeout_s=1.0)
    m.request(2, MAGNETISE, 0.02, now_s=0.0)
    m.on_board([0.0] * 8, True, 0.1)
    m.tick(0.2)
    assert m.phase(m.slot(2), 0.2) == MagnetPhase.PULL_IN
    m.tick(1.2)
    assert m.phase(m.slot(2), 1.2) == MagnetPhase.FAULT and m.health()[0] == Level.ERROR
    assert m.duties(1.2)[1] == 1.0  # the command keeps going
    m.on_board([0.0, 1.0] + [0.0] * 6, True, 1.3)
    assert m.phase(m.slot(2), 1.3) == MagnetPhase.HOLD
    before = m.duties(2.0)
    m.on_board([math.nan] * 8, False, 2.0)
    assert m.duties(2.0) == before and m.health()[0] == Level.WARN
    # A relay stuck ON after a requested release: WARN, cleared when the board confirms OFF.
    m.on_board([0.0, 1.0] + [0.0] * 6, True, 3.0)
    m.request(2, RELEASE, now_s=3.0)
    m.on_board([0.0, 1.0] + [0.0] * 6, True, 3.1)
    m.tick(4.2)
    assert m.health() == (Level.WARN, "slot 2: released, but the board still reports the magnet ON")
    m.on_board([0.0] * 8, True, 4.3)
    assert m.health()[0] == Level.OK
    # The bridge gives up on slot 5's command (BoardStatus.magnet_fault_mask bit 4): FAULT at once.
    m.request(5, MAGNETISE, 0.0, now_s=5.0)
    m.on_board([0.0] * 8, True, 5.1, fault_mask=1 << 4)
    assert m.phase(m.slot(5), 5.1) == MagnetPhase.FAULT and m.health()[0] == Level.ERROR
    assert "slot 5: the board did not confirm" in m.health()[1]
    m.on_board([0.0] * 4 + [1.0] + [0.0] * 3, True, 5.5, fault_mask=0)
    assert m.phase(m.slot(5), 5.5) == MagnetPhase.HOLD and m.health()[0] == Level.OK


# ---- state file ---------------------------------------------------------------------------------

def test_state_file_round_trip_is_atomic_and_bad_files_are_refused(tmp_path):
    path = tmp_path / "sub" / "slots.json"
    recs = [SlotRecord(1, True, 2, 0.025, 0.024, 0), SlotRecord(2, False)]
    save_state(path, recs, 1000.0)
    assert [p.name for p in path.parent.iterdir()] == ["slots.json"]  # no temp file left
    back = load_state(path, 1010.0, 60.0, 8)
    assert back[0] == recs[0] and back[1].slot == 2 and math.isnan(back[1].declared_mass_kg)
    assert load_state(tmp_path / "absent.json", 0.0, 60.0, 8) is None
    with pytest.raises(StateFileError, match="s old"):
        load_state(path, 2000.0, 60.0, 8)
    path.write_text(path.read_text()[:25])
    with pytest.raises(StateFileError, match="not valid JSON"):
        load_state(path, 1010.0, 60.0, 8)
    path.write_text(json.dumps({"version": 1, "written_unix_s": 1000.0, "slots": [{"slot": 9, "on": True}]}))
    with pytest.raises(StateFileError, match="slot 9 out of range"):
        load_state(path, 1010.0, 60.0, 8)


@pytest.mark.parametrize("content, reason", [
    (b"\xff\xfe not utf-8", "not UTF-8"),
    (b'{"version": 1, "written_unix_s": "yesterday", "slots": []}', "no finite written_unix_s"),
    (b'{"version": 1, "written_unix_s": null, "slots": []}', "no finite written_unix_s"),
    (b'{"version": 1, "slots": []}', "no finite written_unix_s"),
    (b'{"version": 1, "written_unix_s": true, "slots": []}', "no finite written_unix_s"),
    (b'{"version": 1, "written_unix_s": 1000.0, "slots": 5}', "malformed slot entry"),
    (b'{"version": 1, "written_unix_s": 1000.0, "slots": [7]}', "malformed slot entry"),
    (b'{"version": 1, "written_unix_s": 1000.0, "slots": [{"slot": "x", "on": 1}]}',
     "malformed slot entry"),
    (b'{"version": 1, "written_unix_s": 5000.0, "slots": []}', "in the future"),
    (b'[1, 2]', "expected a version 1"),
])
def test_a_bad_state_file_is_refused_with_its_reason_never_raised_otherwise(tmp_path, content,
                                                                             reason):
    """Whatever is in the file, load_state refuses it with StateFileError (which the node logs and
    counts) - a corrupt file must not stop the slot manager from starting."""
    path = tmp_path / "slots.json"
    path.write_bytes(content)
    with pytest.raises(StateFileError, match=reason):
        load_state(path, 1010.0, 60.0, 8)


def test_a_state_file_a_few_seconds_ahead_is_still_read(tmp_path):
    path = tmp_path / "slots.json"
    save_state(path, [SlotRecord(1, True, 1, 0.025, 0.025, 0)], 1012.0)   # 2 s ahead
    assert load_state(path, 1010.0, 60.0, 8)[0].on is True


def test_default_state_file_is_under_ros_home_per_namespace(monkeypatch, tmp_path):
    monkeypatch.setenv("ROS_HOME", str(tmp_path))
    assert default_state_file("slot_manager", "/ductopus1") == \
        tmp_path / "ductopus" / "ductopus1_slot_manager_slots.json"


# ---- contract ------------------------------------------------------------------------------------

def test_config_file_equals_the_dataclass_defaults():
    flat = P.read_parameter_file(CONFIG / "slot_manager.yaml")
    assert P.from_flat(SlotManagerParams, flat) == SlotManagerParams()
    assert set(flat) == set(P.to_flat(SlotManagerParams()))


def test_enums_equal_the_message_constants():
    from ductopus_interfaces.msg import SlotState

    for e in MagnetPhase:
        assert getattr(SlotState, f"MAGNET_{e.name}") == e.value
    for e in LoadStatus:
        assert getattr(SlotState, f"LOAD_{e.name}") == e.value


# ---- with the ROS-free closed loop (core simulator, mocap pipeline, controller, allocator) ----

def test_core_closed_loop_estimates_the_paper_loads_and_detects_a_real_drop():
    from ductopus_ros.core.allocation.actuator_allocator import Allocator
    from ductopus_ros.core.control.attitude_controller import AttitudeController, Setpoint
    from ductopus_ros.core.sim.closed_loop import ClosedLoop
    from ductopus_ros.core.sim.sim import InitialParams, SimConfig, Simulator

    v = P.VehicleParams()
    sim = Simulator(v, SimConfig(initial=InitialParams(altitude_m=1.0, hovering=True)))
    m = make()
    loop = ClosedLoop(sim, AttitudeController(v), Allocator(v), slot_manager=m)
    load = 0.0

    def fly(seconds: float) -> None:
        loop.run(seconds, Setpoint(thrust_n=(v.body.mass_kg + load) * G), log=False)

    fly(1.5)
    loaded: list[int] = []
    # The paper's flight: 25, 35, 45 g (weights + 15 g module), placed where the manager says.
    for mass in (0.025, 0.035, 0.045):
        k = m.suggest_slot(mass)
        assert m.request(k, MAGNETISE, mass, now_s=sim.time()).success
        loop.drive_magnets()
        assert sim.attach_load([k], mass).success
        load += mass
        fly(3.0)  # seen, attributed and estimated within 3 s of simulated time
        s = m.slot(k)
        assert s.load == LoadStatus.ATTACHED, (k, m.last_event)
        assert s.estimated_mass_kg == pytest.approx(mass, rel=0.15), (k, m.last_event)
        loaded.append(k)
        assert sorted(x.number for x in m.slots if x.load == LoadStatus.ATTACHED) == sorted(loaded)
        print(f"{mass * 1e3:.0f} g on slot {k}: estimated {s.estimated_mass_kg * 1e3:.1f} g "
              f"within 3 s of simulated time")
    assert sorted(x.number for x in m.slots if x.on) == sorted(loaded)
    # The magnet of the 45 g load browns out on the board (the manager still commands it on):
    # the sim drops the load, the manager sees its torque vanish.
    k45 = next(x.number for x in m.slots if x.declared_mass_kg == 0.045)
    loop.force_magnet(k45, 0.0)
    load -= 0.045
    fly(3.0)
    assert m.slot(k45).load == LoadStatus.DROPPED and m.slot(k45).on
    assert f"UNEXPECTED DROP on slot {k45}" in m.last_event
