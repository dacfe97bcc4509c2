"""Actuator allocation: the allocator (``actuator_allocator``, wrapped by the actuator_allocator
node) and the forward actuator model it inverts (``actuator_model``, also the simulator's plant).

May import: ``core.util``.
"""
