# mocap_ingest parameters (ROS 2 parameter file). `/**/mocap_ingest` matches the node in any
# namespace. Defaults equal ductopus_ros.core.mocap.mocap_ingest.MocapIngestParams (a test checks).
# Start: ros2 run ductopus_ros mocap_ingest --ros-args --params-file config/mocap_ingest.yaml
/**/mocap_ingest:
  ros__parameters:
    source: natnet               # natnet: read OptiTrack Motive directly | topic: PoseStamped from a ROS mocap driver
    up_axis: y_up                # Motive up axis: y_up (Motive default) or z_up; Motive X is taken as north
    diagnostics_period_s: 1.0    # s, period of /diagnostics (rate, drops, latency percentiles)
    latency_window: 4096         # samples kept for the latency / age percentiles
    natnet:
      server_address: 127.0.0.1  # Motive host
      command_port: 1510         # Motive command port (Motive default 1510)
      transport: unicast         # unicast (connect + keep-alive; frames come to our command socket) | multicast
      multicast_address: ""      # group to join; "" = announced by Motive (default 239.255.42.99)
      data_port: 0               # multicast data port; 0 = announced by Motive (default 1511)
      local_interface: 127.0.0.1 # our interface address towards Motive (bind, multicast join)
      rigid_body_name: ductopus  # Motive rigid-body name, mapped to its streaming id via the model definitions
      rigid_body_id: -1          # use this streaming id instead of the name (-1 = look the name up)
      keepalive_period_s: 1.0    # s, unicast keep-alive
      connect_retry_s: 0.5       # s, CONNECT repeated until Motive answers
      echo_period_s: 1.0         # s, echo requests for the Motive-clock -> our-clock mapping (0 = off)
      socket_buffer_bytes: 2097152  # receive buffer (bytes)
      rt_priority: 0             # SCHED_FIFO priority of the receive thread (1-99, needs CAP_SYS_NICE); 0 = normal
    topic:
      input_topic: ""            # PoseStamped (ENU world, FLU body, REP 103); "" = mocap/pose
    health:
      stale_frames: 3            # frames without a fresh valid pose -> stale (25 ms at 120 Hz)
      nominal_rate_hz: 120.0     # Hz, frame rate assumed until learned from the capture stamps
      jump_position_m: 0.10      # m, allowed position step beyond max_speed_m_s * dt
      max_speed_m_s: 10.0        # m/s
      jump_angle_rad: 0.25       # rad, allowed attitude step beyond max_rate_rad_s * dt
      max_rate_rad_s: 30.0       # rad/s
      reaccept_frames: 10        # consecutive jumps / out-of-order samples before the new pose / stream is accepted
      stale_republish_s: 0.1     # s, period of re-publishing a stale state
      max_age_s: 0.5             # s, drop samples captured longer ago (replayed/forged/other clock); 0 = off (bag replay)
      future_tolerance_s: 0.05   # s, how far in the future a capture stamp may be
    filter:
      rate_cutoff_hz: 30.0       # Hz, first-order low-pass of body rates (lag ~ 1/(2 pi fc) = 5.3 ms)
      velocity_cutoff_hz: 10.0   # Hz, first-order low-pass of velocity
