"""Motion capture input. Modules:

* ``natnet_messages`` - the NatNet records, message ids, versions, errors and wire layouts;
* ``natnet_decode`` - packet bytes to records (strict: a bad packet raises, never a wrong pose);
* ``natnet_encode`` - records to packet bytes (the Motive emulator, the client's requests, tests);
* ``natnet_client`` - the NatNet client on plain sockets;
* ``mocap_ingest`` - frame processing: health, filtering, clock mapping (wrapped by the
  mocap_ingest node).

May import: ``core.util``.
"""
