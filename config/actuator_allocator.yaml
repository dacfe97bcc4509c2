# actuator_allocator parameters (ROS 2 parameter file; `/**` so any namespace works).
# Start with the vehicle file too (the allocator uses rotor.*, vane.* from it):
#   ros2 run ductopus_ros actuator_allocator --ros-args --params-file config/ductopus.yaml \
#       --params-file config/actuator_allocator.yaml
# Values equal the defaults of ductopus_ros.core.allocation.actuator_allocator.AllocatorConfig (a test keeps them equal).
/**:
  ros__parameters:
    compensate_airspeed: true    # divide vane demand by (mean W^2 / W_ref^2) so vane torque is thrust-independent
    airspeed_factor_min: 0.05    # floor of that factor (near idle the vanes saturate instead)
    wrench_timeout_s: 0.2        # no control/wrench for 200 ms (a dead controller) -> zero rotor commands
    mode_timeout_s: 0.5          # no control/eso for 500 ms -> treated as disarmed
    watchdog_rate_hz: 50.0       # zero commands are repeated at this rate while timed out
