"""Bag files: the rosbag2 MCAP reader/writer (``rosbag2``) and message definitions
(``msg_definitions``), used by the bag_record and bag_play nodes and the tools.

May import: ``core.util``.
"""
