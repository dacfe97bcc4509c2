"""Parameters of the slot manager (``config/slot_manager.yaml``): :class:`SlotManagerParams`.

Owns the parameter dataclass only (magnet drive, limits, node timing, adoption, state file and
estimator settings, each with unit, description and range); every other payload module reads it.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..util.params import ParameterError, spec


@dataclass(frozen=True)
class SlotManagerParams:
    """Parameters of the slot manager node (``config/slot_manager.yaml``)."""

    # Magnet drive (hit and hold).
    pull_in_duty: float = spec(1.0, "1", "PWM duty right after magnetising (pull-in, 'hit')",
                               lo=0.0, hi=1.0, lo_open=True)
    pull_in_time_s: float = spec(0.3, "s", "how long the pull-in duty lasts before the hold duty",
                                 lo=0.0, hi=10.0)
    hold_duty: float = spec(1.0, "1",
                            "PWM duty while holding; the paper's 60 g / 110 g were measured at "
                            "full duty. Lower it to limit coil heating: capacity scales with it "
                            "(hold model) and requests are checked against the reduced capacity",
                            lo=0.0, hi=1.0, lo_open=True)
    # Limits.
    hold_safety_factor: float = spec(1.0, "1",
                                     "capacity = hold-model capacity at hold duty / this factor",
                                     lo=1.0, hi=10.0)
    max_vane_authority_fraction: float = spec(
        0.8, "1", "largest share of the vane torque C_Mdelta*ddelta_max (per roll/pitch axis) "
        "the loads may use; the rest is left for attitude control (1.0: the paper's ~70 g "
        "unilateral bound)", lo=0.0, hi=1.0, lo_open=True)
    nominal_load_kg: float = spec(0.025, "kg",
                                  "mass assumed when suggesting a slot for an undeclared load",
                                  lo=0.0, lo_open=True, hi=1.0)
    # Node timing.
    update_rate_hz: float = spec(50.0, "Hz", "hit-and-hold schedule and adoption timer", lo=1.0,
                                 hi=1000.0)
    state_rate_hz: float = spec(1.0, "Hz", "slots/state is re-published at this low rate (and on "
                                "every change)", lo=0.05, hi=50.0)
    # Adoption at start-up.
    adoption_timeout_s: float = spec(5.0, "s",
                                     "give up waiting for the board or a previous instance; then "
                                     "keep ON what anything reports ON, switch nothing off",
                                     lo=0.0, hi=120.0)
    adoption_min_wait_s: float = spec(1.0, "s",
                                      "wait at least this long for a previous instance's latched "
                                      "state before adopting (DDS discovery time)", lo=0.0,
                                      hi=60.0)
    state_file: str = spec("", "", "crash-safe state file, rewritten atomically on every change; "
                           "empty: $ROS_HOME/ductopus/<node name>_slots.json (ROS_HOME defaults "
                           "to ~/.ros); 'none': no file")
    state_file_max_age_s: float = spec(900.0, "s",
                                       "ignore a state file older than this at start-up", lo=0.0)
    board_confirm_timeout_s: float = spec(1.5, "s",
                                          "a board report that contradicts the command for this "
                                          "long marks the slot MAGNET_FAULT", lo=0.0, hi=60.0)
    # Estimation from the ESO disturbance torque.
    eso_filter_time_constant_s: float = spec(
        0.15, "s", "first-order low-pass on the ESO roll/pitch disturbance torque (the 200 Hz "
        "signal is noisy); 99 % of a step after 4.6 time constants", lo=0.0, lo_open=True, hi=5.0)
    settle_time_s: float = spec(0.4, "s", "the filtered torque must stay within the settle "
                                "tolerance this long before a step is evaluated", lo=0.0, hi=10.0)
    settle_tolerance_n_m: float = spec(0.003, "N m", "largest change between the means of the "
                                       "two halves of the settle window that counts as steady",
                                       lo=0.0, lo_open=True)
    detect_mass_kg: float = spec(0.010, "kg", "smallest load step detected (torque step "
                                 "m g (l_p + l_3)); smaller changes are tracked as drift",
                                 lo=0.0, lo_open=True)
    max_body_rate_rad_s: float = spec(0.6, "rad/s", "no step is evaluated while the ESO's roll or "
                                      "pitch rate estimate exceeds this (manoeuvres)", lo=0.0,
                                      lo_open=True)
    azimuth_tolerance_deg: float = spec(30.0, "deg", "largest angle between a torque step and a "
                                        "slot's torque direction to attribute it to that slot",
                                        lo=1.0, hi=90.0)
    drop_mass_tolerance: float = spec(0.5, "1", "relative mass tolerance for matching a negative "
                                      "torque step to a held load (drop detection)", lo=0.0,
                                      lo_open=True, hi=5.0)
    mass_mismatch_fraction: float = spec(0.3, "1", "warn when estimated and declared mass differ "
                                         "by more than this fraction", lo=0.0, lo_open=True)
    baseline_time_constant_s: float = spec(5.0, "s", "slow tracking of sub-threshold drift of the "
                                           "disturbance torque", lo=0.0, lo_open=True)
    refine_time_s: float = spec(3.0, "s", "after an attach, the mass estimate follows the settled "
                                "torque this long (the ESO keeps converging)", lo=0.0, hi=60.0)
    max_sample_gap_s: float = spec(0.5, "s", "an ESO gap longer than this restarts the filter",
                                   lo=0.0, lo_open=True)
    release_confirm_window_s: float = spec(5.0, "s", "a torque step within this time after a "
                                           "release is attributed to the released load", lo=0.0)

    def __post_init__(self) -> None:
        if self.hold_duty > self.pull_in_duty:
            raise ParameterError(
                f"hold_duty = {self.hold_duty}: expected <= pull_in_duty = {self.pull_in_duty} "
                "(hit and hold: the hold duty is the lower one)")
