# Attitude reference for attitude_controller, on `control/setpoint`.

uint8 THRUST_DIRECT=0       # use `thrust` as the collective thrust demand
uint8 THRUST_ALTITUDE=1     # altitude hold: track `altitude` (outer loop with its own ESO)

std_msgs/Header header
float64 roll                # rad, ZYX roll reference (FRD, right wing down positive)
float64 pitch               # rad, ZYX pitch reference (nose up positive)
float64 yaw                 # rad, ZYX yaw reference in NED (0 = north, clockwise from above positive)
float64 yaw_rate            # rad/s, feed-forward yaw rate (0 if unused)
float64 thrust              # N, collective thrust along body -z (upwards), THRUST_DIRECT mode
uint8 thrust_mode           # THRUST_* constant
float64 altitude            # m, height above the mocap origin (up positive = -z_ned), THRUST_ALTITUDE mode
float64 climb_rate          # m/s, feed-forward climb rate (up positive), THRUST_ALTITUDE mode
bool position_hold          # when true the outer loop computes roll/pitch from `position` (roll/pitch above ignored)
geometry_msgs/Point position  # m, world NED target for position hold
