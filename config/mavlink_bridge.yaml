# mavlink_bridge node: MAVLink 2 link to the flight board. ROS 2 parameter file; `/**`
# so any namespace works. Units in brackets. Defaults equal ductopus_ros.core.mavlink.mavlink_bridge.BridgeParams
# (test/test_mavlink_core.py keeps them equal). The maps (maps.*) must match the board firmware
# (docs/real-vehicle.md, the flight-board firmware contract) and the sim's board stand-in.
/**:
  ros__parameters:
    link:
      connection: "udpout:127.0.0.1:14550"  # pymavlink string: udpin:0.0.0.0:14550 | udpout:HOST:PORT | tcp:HOST:PORT | /dev/ttyACM0
      baud: 921600                 # [bit/s] serial only
      system_id: 1                 # our system id (companion computer shares the vehicle's)
      component_id: 191            # MAV_COMP_ID_ONBOARD_COMPUTER
      target_system: 1             # flight board
      target_component: 1          # MAV_COMP_ID_AUTOPILOT1 (0 = any component of target_system)
      heartbeat_period_s: 1.0      # [s] our HEARTBEAT
      link_timeout_s: 1.0          # [s] board "down" after this long without any of its frames
      heartbeat_timeout_s: 3.0     # [s] ... or this long without its HEARTBEAT (sent at 1 Hz)
      timesync_period_s: 1.0       # [s] TIMESYNC round-trip probe (0 = off)
      command_timeout_s: 0.1       # [s] COMMAND_ACK wait before a retry (confirmation + 1)
      command_retries: 5           # retries before giving up -> slot FAULT
      reconnect_period_s: 0.5      # [s] reopen a failed transport (serial unplugged) this often
      magnet_adopt_wait_s: 2.0     # [s] wait for SERVO_OUTPUT_RAW after link-up before commanding magnets
      signing_key_file: ""         # 32-byte key (raw or 64 hex digits), mode 0600; "" = no signing
      require_signing: false       # reject + count unsigned / wrongly signed frames; no key = refuse to start
      signing_link_id: 0           # MAVLink 2 signing link id
      serial_backlog_bytes: 256    # [byte] serial: skip an actuator frame while this much is unsent (latest wins)
    maps:
      actuators:                   # SET_ACTUATOR_CONTROL_TARGET controls[0..1] rotors 0..1, [2..5] vanes -1..1
        rotor_speed_full_rad_s: 1400.0  # [rad/s] rotor speed at ESC command 1 (= rotor.speed_max_rad_s)
        rotor_exponent: 1.0        # cmd = (w / w_full)^(1/exponent); 2 = command linear in thrust
        vane_full_scale: 85.7      # [vane unit] deflection at servo command +-1 (= vane.deflection_max)
        vane_sign: [1.0, 1.0, 1.0, 1.0]  # servo direction of delta_1..delta_4
        vane_trim: [0.0, 0.0, 0.0, 0.0]  # [vane unit] angle at servo command 0
        actuator_group: 0          # group_mlx the board's pass-through mixer reads
      magnets:
        method: servo              # servo: MAV_CMD_DO_SET_SERVO (PWM = duty) | relay: MAV_CMD_DO_SET_RELAY (on/off)
        servo_channels: [9, 10, 11, 12, 13, 14, 15, 16]  # board outputs of slots 1..8 (SERVO_OUTPUT_RAW servoN_raw)
        relay_instances: [0, 1, 2, 3, 4, 5, 6, 7]        # relay mode: DO_SET_RELAY instance of slots 1..8
        pwm_off_us: 1000           # [us] duty 0
        pwm_full_us: 2000          # [us] duty 1
        relay_on_threshold: 0.05   # relay mode: duty >= this switches the relay on
      rc:                          # RC_CHANNELS -> rc/joy (sensor_msgs/Joy)
        axis_channels: [1, 2, 3, 4]    # axes[0..3] = roll, pitch, throttle, yaw (AETR)
        axis_reverse: [0, 0, 0, 0]     # 1 flips the axis
        button_channels: [5, 6, 7, 8]  # buttons[0..3] = arm switch, kill switch, aux1, aux2
        rc_center_us: 1500.0       # [us] centred stick
        rc_half_range_us: 500.0    # [us] centre to full stick
        button_threshold_us: 1700.0  # [us] switch at or above = pressed
    poll_rate_hz: 100.0            # [Hz] link timers run at least this often (frames are read on arrival)
    status_rate_hz: 10.0           # [Hz] board/status
    mode_poll_rate_hz: 10.0        # [Hz] control/eso mode read before every actuator command and at least this often
    diagnostics_rate_hz: 1.0       # [Hz] /diagnostics
    forward_mocap: true            # mocap/pose -> ATT_POS_MOCAP
    forward_mocap_rate_hz: 30.0    # [Hz] newest pose forwarded this often (not in the control path); 0 = every pose
    publish_rc: true               # RC_CHANNELS -> rc/joy
    rearm_on_restart: false        # restarted with the controller ARMED but the board disarmed: re-arm? (false = safe)
