# Vehicle state from motion capture (or the simulator's truth), in NED world / FRD body frames.
# Published by mocap_ingest on `state`; consumed by attitude_controller and slot_manager.

uint8 SOURCE_UNKNOWN=0
uint8 SOURCE_NATNET=1       # OptiTrack Motive over NatNet, decoded by mocap_ingest
uint8 SOURCE_POSE_TOPIC=2   # geometry_msgs/PoseStamped from a ROS mocap driver
uint8 SOURCE_SIM_TRUTH=3    # the simulator's true state (sim/true_state, or `state` in truth mode)

std_msgs/Header header                    # stamp: capture (camera mid-exposure) time on our clock; frame_id "ned"
geometry_msgs/Quaternion orientation      # q_ned_frd: rotation body FRD -> world NED, unit norm, w >= 0 not required (sign continuous)
float64 roll                              # rad, ZYX Euler angle about body x, (-pi, pi]
float64 pitch                             # rad, ZYX Euler angle about body y, [-pi/2, pi/2]
float64 yaw                               # rad, ZYX Euler angle about world z (down), (-pi, pi]; 0 = nose north
geometry_msgs/Vector3 angular_velocity    # rad/s, body FRD (p, q, r), low-pass filtered
geometry_msgs/Point position              # m, world NED (origin: mocap origin)
geometry_msgs/Vector3 velocity            # m/s, world NED, low-pass filtered
bool tracking_valid                       # the mocap system says the rigid body is tracked
bool stale                                # no fresh valid sample for the configured number of frames
float64 age                               # s, capture time -> publish time (latency of this sample)
uint64 frame_number                       # mocap frame number (NatNet) or a running count
uint8 source                              # SOURCE_* constant
