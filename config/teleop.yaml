# teleop node: pilot input (sensor_msgs/Joy on `joy`) -> control/setpoint (paper Sec. VI-B).
# ROS 2 parameter file; `/**` so any namespace works. Units in brackets; defaults equal the
# dataclass ductopus_ros.core.control.teleop.TeleopParams (a test keeps them equal).
# Defaults suit a mode-2 gamepad through the ROS `joy` game_controller_node
# (axes LEFTX=0 LEFTY=1 RIGHTX=2 RIGHTY=3, left/up positive; buttons A=0 B=1 X=2 Y=3 BACK=4).
# For the board's RC receiver run with `-r joy:=rc/joy` and set the indices to the bridge's
# channel map (docs/nodes.md, teleop and mavlink_bridge), usually arm_mode: switch.
/**:
  ros__parameters:
    rate_hz: 50.0                  # [Hz] setpoint publish rate
    joy_timeout_s: 0.5             # [s] no valid Joy for this long = lost pilot
    axis_roll: 2                   # right stick x
    axis_pitch: 3                  # right stick y
    axis_yaw: 0                    # left stick x (yaw RATE, integrated to a yaw reference)
    axis_throttle: 1               # left stick y (thrust, or climb rate with altitude hold)
    invert_roll: true              # joy: left = +1; roll right-wing-down = +
    invert_pitch: true             # joy: up = +1; stick forward pitches the nose down (-)
    invert_yaw: true               # joy: left = +1; yaw clockwise from above = +
    invert_throttle: false
    deadband: 0.05                 # [1] roll/pitch/yaw deadband, output rescaled (continuous)
    throttle_deadband: 0.05        # [1] round the throttle centre (hover thrust / zero climb)
    expo_roll_pitch: 0.3           # [1] y = (1-e) x + e x^3
    expo_yaw: 0.2
    expo_throttle: 0.0
    roll_max_rad: 0.35             # [rad] 20 deg at full stick
    pitch_max_rad: 0.35            # [rad]
    yaw_rate_max_rad_s: 1.5        # [rad/s]
    yaw_lead_max_rad: 0.6          # [rad] yaw reference may lead the measured yaw by this much
    thrust_min_n: 0.0              # [N] throttle fully down
    thrust_hover_n: 15.6           # [N] throttle centre: 1.59 kg x 9.81 (no payload)
    thrust_max_n: 25.0             # [N] throttle fully up
    climb_rate_max_m_s: 1.0        # [m/s] full throttle with altitude hold on
    altitude_min_m: 0.0            # [m] altitude reference limits (up positive)
    altitude_max_m: 3.0
    altitude_hold: false           # start in direct thrust
    altitude_hold_button: 3        # Y toggles altitude hold (captures the measured altitude); -1 none
    arm_mode: momentary            # momentary: arm_button arms, disarm_button disarms; switch: on/off
    arm_button: 0                  # A
    arm_axis: -1                   # an axis as arm switch (> switch_axis_threshold = on); -1 none
    disarm_button: 1               # B
    kill_button: 4                 # BACK: emergency stop (latched in the controller)
    kill_axis: -1
    switch_axis_threshold: 0.5
    arm_requires_throttle_low: true  # arming only with the throttle stick low
    throttle_low_max: -0.8         # [1] throttle stick value counted as low
    kill_retry_s: 0.5              # [s] repeat the emergency stop while the kill switch is on, until confirmed
    lost_thrust_policy: hold_last  # hold_last (<= hover) | hover | altitude_hold (needs a fresh state)
    state_timeout_s: 0.5           # [s] state older than this is not used for yaw follow / altitude capture
