# Per-axis extended-state-observer and control-law signals of attitude_controller, on `control/eso`.
# Arrays are indexed [roll, pitch, yaw].

uint8 MODE_DISARMED=0
uint8 MODE_ARMED=1
uint8 MODE_FAILSAFE=2       # no fresh valid state: level attitude, thrust ramp down, then disarm
uint8 MODE_EMERGENCY=3      # emergency stop latched: rotors zero

uint8 CONTROLLER_LADRC=0
uint8 CONTROLLER_PID=1

std_msgs/Header header
uint8 mode                  # MODE_* constant: the controller's safety state
uint8 controller            # CONTROLLER_* constant
float64[3] reference        # rad, attitude reference per axis
float64[3] z1               # rad, ESO estimate of the angle
float64[3] z2               # rad/s, ESO estimate of the angle rate
float64[3] z3               # rad/s^2, ESO estimate of the total disturbance f
float64[3] u0               # rad/s^2, control law output k_p (r - z1) - k_d z2
float64[3] u                # N m, torque demand (u0 - z3) / b0
float64[3] b0               # 1/(kg m^2), control gain estimate per axis
float64[3] disturbance_torque  # N m, external torque estimate z3 / b0 (load torque, as a body FRD torque)
bool altitude_active        # altitude hold outer loop running
float64 altitude_disturbance   # m/s^2, altitude ESO total disturbance (NaN when inactive)
float64 estimated_mass      # kg, total mass implied by the altitude ESO (NaN when inactive)
uint64 steps                # control steps since start
uint64 predict_only_steps   # steps without a new measurement
uint64 rejected_inputs      # NaN/inf or invalid inputs dropped
