# Actuator demand from actuator_allocator, on `actuators/command`; to the sim or the MAVLink bridge.

uint16 SAT_NONE=0
uint16 SAT_ROLL=1           # roll torque clipped by the vane deflection limit
uint16 SAT_PITCH=2          # pitch torque clipped by the vane deflection limit
uint16 SAT_YAW=4            # yaw torque reduced to honour rotor limits
uint16 SAT_THRUST_LOW=8     # thrust raised to the rotor minimum
uint16 SAT_THRUST_HIGH=16   # thrust reduced to the rotor maximum
uint16 SAT_ROTOR1=32        # upper rotor at a speed limit
uint16 SAT_ROTOR2=64        # lower rotor at a speed limit

std_msgs/Header header      # stamp: time the command was computed
float64[2] rotor_speed      # rad/s, [W1 upper, W2 lower]; 0 when disarmed
float64[4] vane_angle       # vane units (config vane.unit_deg degrees each), [delta_1 .. delta_4]
geometry_msgs/Vector3 torque_requested   # N m, body FRD, from control/wrench
float64 thrust_requested    # N, along body -z
geometry_msgs/Vector3 torque_achieved    # N m, body FRD, what the commanded actuators produce (model)
float64 thrust_achieved     # N
uint16 saturation           # bitmask of SAT_* flags
bool armed                  # false: rotors commanded to zero
uint64 sequence             # running count of commands
builtin_interfaces/Time source_stamp     # header stamp of the state sample the command derives from (latency tracing)
