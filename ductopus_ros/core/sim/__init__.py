"""The simulator: rigid-body dynamics, payloads, mocap emulation, the Motive emulator
(``motive_server``), the flight-board stand-in (``board_standin``) and the simulator itself
(``sim``, wrapped by the sim node).

May import: every other ``core`` subpackage (it stands in for the vehicle,
Motive and the board, and runs the real controller in its ROS-free closed loop).
"""
