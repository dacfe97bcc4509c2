# sim node parameters (ROS 2 parameter-file form). Start with the vehicle file too:
#   ros2 run ductopus_ros sim --ros-args --params-file config/ductopus.yaml --params-file config/sim.yaml
# Units are SI. ASSUMPTION marks values not measured on the prototype. The dataclasses in
# ductopus_ros/core/sim/sim.py (SimConfig, SimNodeParams) hold the same defaults and validate
# every value at start-up (a bad value stops the node with the key, value and expectation).
# Node parameters marked (live) can be changed at run time; SimConfig values changed at run
# time take effect on the next sim/reset; the rest need a restart.
/**:
  ros__parameters:
    # --- core simulator (SimConfig) ------------------------------------------------------------
    physics:
      rate_hz: 1000.0                  # fixed RK4 integration rate of the 6-DOF rigid body
      linear_drag_n_s_m: 0.05          # translational drag. ASSUMPTION
      angular_drag_n_m_s: 0.0          # rotational damping per axis (the ESO sees it as disturbance)
    ground:
      enabled: true                    # flat floor; the vehicle rests on it until thrust > weight
      floor_z_ned_m: 0.0               # floor at the mocap origin
      rest_height_m: 0.12              # CG height when standing on the landing gear. ASSUMPTION
    gust:
      force_std_n: 0.0                 # Gauss-Markov gust force per NED axis (0: calm air)
      torque_std_n_m: 0.0              # torque noise per FRD axis
      time_constant_s: 0.5             # correlation time
    mocap:                             # emulated OptiTrack
      rate_hz: 120.0                   # Motive default; 240 and 360 possible
      latency_s: 0.005                 # mid-exposure -> delivery. ASSUMPTION
      latency_jitter_s: 0.0005         # uniform extra latency per frame
      position_noise_m: 0.0002         # white noise per axis. ASSUMPTION
      attitude_noise_rad: 0.0001       # white noise per body axis (0.006 deg). ASSUMPTION
      dropout_probability: 0.0         # frames lost on the way
      tracking_loss_rate_hz: 0.0       # mean rate of tracking-loss periods (Poisson)
      tracking_loss_duration_s: 0.2    # mean duration of one
      seed: 1
    actuators:
      lag_enabled: true                # rotor.time_constant_s, vane servo rate limit + lag (config/ductopus.yaml)
    initial:                           # applied at start and on sim/reset
      altitude_m: 0.0                  # reference-point height; <= ground.rest_height_m: standing on the floor
      hovering: false                  # true: rotors at hover speed (attach tests without a take-off)
      north_m: 0.0
      east_m: 0.0
      yaw_rad: 0.0
    battery:                           # simple 4S LiPo for board/status
      capacity_ah: 10.0                # (paper) 10000 mAh
      voltage_full_v: 16.8
      voltage_empty_v: 14.0
      internal_resistance_ohm: 0.015   # ASSUMPTION
      hover_current_a: 22.0            # at bare-vehicle hover thrust; ~ thrust^1.5. ASSUMPTION
      idle_current_a: 0.5
    seed: 1                            # gusts
    # --- node (SimNodeParams) --------------------------------------------------------------------
    publish_state: false               # (live) also publish the truth on `state` (no mocap_ingest needed)
    truth_rate_hz: 200.0               # (live) sim/true_state rate
    lockstep: false                    # step only when the command for the previous step arrived
    lockstep_period_s: 0.005           # simulated time per lockstep step (the 200 Hz control period)
    lockstep_timeout_s: 0.5            # (live) wall time to wait for that command before stepping anyway
    real_time_factor: 1.0              # (live) simulated s per wall s, when not in lockstep
    pacing_period_s: 0.002             # wall period of the pacing timer
    clock:
      publish: false                   # /clock with simulated time; run other nodes with use_sim_time:=true
    board:
      mode: ros                        # ros: actuators/command + slots/magnets; mavlink: MAVLink flight-board stand-in
      connection: udpin:127.0.0.1:14560  # board side of the MAVLink link (mavlink mode)
      system_id: 1
      watchdog_timeout_s: 0.2          # armed and no actuator command this long -> rotors stop (magnets kept)
      status_rate_hz: 10.0             # (live) board/status rate in ros mode
      signing_key_hex: ""              # 64 hex digits for MAVLink 2 signing (mavlink mode)
    natnet:                            # Motive emulation for mocap_ingest (source: natnet)
      enabled: false
      bind_address: 127.0.0.1
      command_port: 1510               # Motive's ports; 0 picks free ones (logged)
      data_port: 1511
      multicast_address: ""            # e.g. 239.255.42.99; empty: unicast to connected clients
      version: [4, 1, 0, 0]            # NatNet 3.0, 3.1, 4.0 or 4.1 as [major, minor, 0, 0]
      rigid_body_name: ductopus
      rigid_body_id: 1
      up_axis: "y"                     # "y" (Motive default) or "z" (quoted: YAML reads a bare y as true)
