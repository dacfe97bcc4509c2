"""Motion capture input: the NatNet codec (``natnet``), the NatNet client (``natnet_client``) and
frame processing - health, filtering, clock mapping (``mocap_ingest``, wrapped by the
mocap_ingest node).

May import: ``core.util``.
"""
