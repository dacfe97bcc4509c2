# attitude_controller parameters (ROS 2 parameter file; `/**` so any namespace works).
# Start with the vehicle file too:
#   ros2 run ductopus_ros attitude_controller --ros-args --params-file config/ductopus.yaml \
#       --params-file config/attitude_controller.yaml
# Values equal the defaults of ductopus_ros.core.control.attitude_controller (ControllerConfig, SchedulingConfig);
# test_controller_core.py keeps them equal. Angles in rad, torques in N m, SI units throughout.
/**:
  ros__parameters:
    controller_type: ladrc               # ladrc (paper Sec. V) or pid (baseline for benchmarks)
    torque_limit_n_m: [0.12, 0.12, 0.2]  # torque demand limit roll, pitch, yaw (roll/pitch: vane authority)
    thrust_max_n: 30.0                   # thrust demand limit
    tilt_max_rad: 0.5                    # roll/pitch reference limit
    arm_tilt_max_rad: 0.35               # arming refused when more tilted than this
    achieved_timeout_s: 0.05             # older achieved wrench ignored: ESO fed the limited demand instead
    ladrc:
      # Bandwidth tuning (Gao 2003): k_p = w_c^2, k_d = 2 w_c; ESO poles at exp(-w_o h).
      # Tuned on the roll-axis model (20 ms servo lag, 860 unit/s slew, 120 Hz mocap, 5 ms latency,
      # 1e-4 rad mocap noise) and checked in the 6-DOF core simulator on the 25/35/45/65 g attach
      # sequence at mocap noise 1e-4 and 1e-3 rad; w_c is bounded by the servo lag/slew, w_o by
      # the mocap noise (faster observers turn it into torque noise that eats the servo slew).
      w_c_rad_s: [10.0, 10.0, 6.0]
      w_o_rad_s: [40.0, 40.0, 24.0]      # must be >= w_c (rejected otherwise); 4 x w_c
      b0_scale: [1.0, 1.0, 1.0]          # b0 = scale / inertia (body.inertia_kg_m2)
      discretization: current            # current (paper: exact ZOH + current correction) | euler
      actuator_model: true               # ESO input = achieved torque through the servo/rotor lag model
      delay_compensation_max_s: 0.05     # ESO corrects at each sample's capture time (age = clock - stamp), predicts to now; 0: off
    pid:
      # Baseline: tau = I (kp e + kd (r' - rate) + ki int e); poles -w, -w, -w/2 with
      # w = 8 rad/s (roll/pitch), 5 rad/s (yaw): among the best of the load-rejection sweep and
      # stable for 10 deg manoeuvres with the slew-limited servo (w = 10 limit-cycles there).
      kp_1_s2: [128.0, 128.0, 50.0]
      kd_1_s: [20.0, 20.0, 12.5]
      ki_1_s3: [256.0, 256.0, 62.5]
      integral_limit_n_m: [0.12, 0.12, 0.2]
      rate_max_rad_s: [3.0, 3.0, 2.0]    # angle -> rate cascade: rate demand limit (large steps)
    reference:                           # reference profile (ADRC "transient profile"): r, r' limited to
      enabled: true                      # what the vehicle can follow, so attitude steps do not saturate
      bandwidth_rad_s: [8.0, 8.0, 6.0]   # and overshoot; constant references pass unchanged
      rate_max_rad_s: [1.5, 1.5, 1.5]
      accel_max_rad_s2: [3.0, 3.0, 4.0]  # roll/pitch: half of vane authority / inertia (0.12/0.02 = 6)
    failsafe:
      mocap_period_s: 0.008333333333333333   # 120 Hz state stream
      stale_frames: 3                    # no fresh valid state for 3 frames (25 ms) -> FAILSAFE
      thrust_fraction: 0.8               # thrust ramps down to 0.8 x hover thrust ...
      ramp_s: 1.0                        # ... over 1 s (level attitude, yaw held)
      timeout_s: 3.0                     # then DISARMED (rotors off); re-arm needs a fresh state
      pilot_lost_s: 3.0                  # teleop/pilot_lost true for 3 s while ARMED -> FAILSAFE (0: off)
    altitude:                            # altitude hold (AttitudeSetpoint.thrust_mode = THRUST_ALTITUDE)
      w_c_rad_s: 2.5
      w_o_rad_s: 10.0                    # its ESO absorbs gravity and added payload mass
      climb_rate_max_m_s: 1.0
      tilt_compensation_min: 0.7
    position:                            # position hold (AttitudeSetpoint.position_hold = true)
      kp_1_s2: 1.2
      kd_1_s: 1.8
      ki_1_s3: 0.1
      integral_limit_m_s2: 1.0
      tilt_max_rad: 0.2
    scheduling:
      rate_hz: 200.0                     # flying: a step + command on every state, and a predict-only tick when none came for 1/rate_hz (500 supported)
      idle_rate_hz: 10.0                 # DISARMED / EMERGENCY (zero rotor demand): ticks, control/wrench and control/eso at 10 Hz; mode changes at once
      mode: timer                        # timer (rclpy timer restarted by each state step, one thread) | thread (dedicated thread, absolute deadlines)
      gc_control: true                   # gc frozen after start-up, young-generation collections after ticks
      eso_every: 1                       # publish control/eso every N-th step ...
      eso_rate_max_hz: 100.0             # ... and at most at 100 Hz while flying (mode changes at once; 0: no limit)
      diagnostics_rate_hz: 1.0
