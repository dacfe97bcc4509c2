"""The simulator: rigid-body dynamics, payloads, mocap emulation, the Motive emulator
(``motive_server``), the flight-board stand-in (``board_standin``), the simulator itself (``sim``,
wrapped by the sim node; its parameters in ``sim_params``), the one ROS-free closed loop
(``closed_loop``: emulated mocap -> the real mocap pipeline -> controller -> allocator -> plant,
with the slot manager when loads are flown), the reduced roll-axis plant (``roll_axis``) and the
roll load-step scenario on it (``load_step``).

May import: every other ``core`` subpackage (it stands in for the vehicle,
Motive and the board, and runs the real mocap pipeline, controller and slot manager in its
ROS-free closed loop).
"""
