"""Attitude and position control: ESO, LADRC, the PID baseline, the outer loops, the attitude
controller with its safety state machine (``attitude_controller``, wrapped by the
attitude_controller node) and the teleop mapping (``teleop``, wrapped by the teleop node).

May import: ``core.util``, ``core.allocation`` (the controller holds an allocator and the
actuator model for its torque limits and the ESO's actuator lag).
"""
