# slot_manager node: the eight electromagnet payload slots (paper Sec. IV).
# ROS 2 parameter file; `/**` so any namespace works. Units in brackets; defaults equal the
# dataclass ductopus_ros.core.payload.slot_manager.SlotManagerParams (a test keeps them equal). Slot geometry and
# the magnet hold model come from config/ductopus.yaml (slots.*, magnet.*, vane.*).
/**:
  ros__parameters:
    # --- magnet drive: hit and hold -------------------------------------------------------
    pull_in_duty: 1.0              # [1] PWM duty right after magnetising
    pull_in_time_s: 0.3            # [s] pull-in duration, then the hold duty
    hold_duty: 1.0                 # [1] holding duty. The paper's 60 g / 110 g were measured at full
                                   # 12 V, so the default keeps full duty. Lower it (e.g. 0.7) to limit
                                   # coil heating: the hold model scales the capacity with it (42 g /
                                   # 77 g at 0.7) and requests are checked against the reduced value.
                                   # A forced load above the hold capacity stays at pull-in duty.
    # --- limits (Sec. IV) -----------------------------------------------------------------
    hold_safety_factor: 1.0        # [1] capacity = hold_capacity_kg(hold_duty) / factor (60 g / 110 g)
    max_vane_authority_fraction: 0.8   # [1] loads may use 80 % of C_Mdelta*ddelta_max = 0.12 N m per
                                   # roll/pitch axis (0.096 N m, 56 g unilateral at 0.175 m); the rest is
                                   # for attitude control. 1.0 gives the paper's ~70 g unilateral bound.
    nominal_load_kg: 0.025         # [kg] mass assumed when suggesting a slot for an undeclared load
    # --- timing ---------------------------------------------------------------------------
    update_rate_hz: 50.0           # [Hz] hit-and-hold schedule, board confirmation, adoption
    state_rate_hz: 1.0             # [Hz] slots/state re-published at this rate (and on every change)
    # --- adoption at start-up (never release unasked) --------------------------------------
    adoption_timeout_s: 5.0        # [s] then adopt whatever was heard; nothing is switched off
    adoption_min_wait_s: 1.0       # [s] wait for a previous instance's latched state (discovery)
    state_file: ''                 # crash-safe state file; '' = $ROS_HOME/ductopus/<node>_slots.json
                                   # (ROS_HOME defaults to ~/.ros); 'none' disables it
    state_file_max_age_s: 900.0    # [s] an older state file is ignored at start-up
    board_confirm_timeout_s: 1.5   # [s] board reports a commanded-ON magnet OFF this long -> MAGNET_FAULT
    # --- attached-load estimation from the ESO disturbance torque ---------------------------
    eso_filter_time_constant_s: 0.15   # [s] first-order low-pass of the 200 Hz roll/pitch disturbance
                                   # torque; a load step is 99 % through after 4.6 T = 0.7 s
    settle_time_s: 0.4             # [s] filtered torque steady this long before a step is evaluated
    settle_tolerance_n_m: 0.003    # [N m] window half-means may differ this much and count as steady (1.7 g)
    detect_mass_kg: 0.010          # [kg] smallest load step detected (0.017 N m at 0.175 m)
    max_body_rate_rad_s: 0.6       # [rad/s] no evaluation during manoeuvres (ESO rate estimate)
    azimuth_tolerance_deg: 30.0    # [deg] torque direction vs slot direction to attribute a step
    drop_mass_tolerance: 0.5       # [1] relative mass match of a negative step to a held load (drop)
    mass_mismatch_fraction: 0.3    # [1] warn when estimated and declared mass differ by more
    baseline_time_constant_s: 5.0  # [s] slow tracking of sub-threshold drift
    refine_time_s: 3.0             # [s] after an attach the mass estimate follows the settled torque this long
    max_sample_gap_s: 0.5          # [s] an ESO gap longer than this restarts the estimator
    release_confirm_window_s: 5.0  # [s] a step this soon after a release is the released load leaving
