"""Shared foundations: parameter dataclasses and validation (``params``), frames, quaternions and
angle wrapping (``frames``), ROS-stamp-shaped time conversion (``stamps``), latency statistics
(``stats``).

May import: no other ``core`` subpackage (numpy and the standard library only).
"""
