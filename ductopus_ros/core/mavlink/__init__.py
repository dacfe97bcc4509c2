"""The MAVLink link to the flight board. Modules:

* ``mavlink_bridge`` - the link logic (transport, telemetry, timers, status; wrapped by the
  mavlink_bridge node);
* ``commands`` - the commands that wait for a COMMAND_ACK: magnets and arm/disarm (a mixin of the
  link);
* ``bridge_params`` - the link's and the node's parameters;
* ``framing`` - frame classification, non-blocking reads, sequence gaps, ``time_usec``;
* ``signing`` - the MAVLink 2 signing key file;
* ``link_state`` - events, the status snapshot, slot command states;
* ``maps`` - the message/actuator maps shared with the board stand-in.

May import: ``core.util``.
"""
