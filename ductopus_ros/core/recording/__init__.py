"""Bag files in rosbag2's MCAP form, without ROS, used by the bag_record and bag_play nodes and
the tools. Modules:

* ``qos`` - offered QoS profiles as rosbag2 records them;
* ``metadata`` - format constants, ``BagError``, ``metadata.yaml`` and the channel QoS string in
  yaml-cpp's layout, the bag's file order;
* ``writer`` - the bag writer (chunking, splits, chunk age limit for kill -9 safety);
* ``reader`` - the bag reader (mcap library);
* ``mcap_scan`` - a record scanner that survives truncated files;
* ``recovery`` - rebuilds killed recordings (``bag_recover``);
* ``msg_definitions`` - message definitions of installed interface types.

May import: ``core.util``.
"""
