"""The MAVLink link to the flight board: the bridge logic (``mavlink_bridge``, wrapped by the
mavlink_bridge node) and the message/actuator maps shared with the board stand-in (``maps``).

May import: ``core.util``.
"""
