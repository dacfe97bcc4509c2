"""Attitude and position control: ESO, LADRC, the PID baseline, the outer loops, the attitude
controller (``attitude_controller``, wrapped by the attitude_controller node) with its parameters
(``controller_config``), inputs and outputs (``controller_io``) and mode/safety state machine
(``safety``), and the teleop mapping (``teleop``, wrapped by the teleop node).

May import: ``core.util``, ``core.allocation`` (allowed for the actuator model; nothing here
uses it since the roll-axis loop moved to the simulator package).
"""
