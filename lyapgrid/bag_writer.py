"""The durable rosbag2 writer lives in :mod:`ros_runtime.bag_writer` (every node process writes its
bag part with it); re-exported here for the bag tools."""
from ros_runtime.bag_writer import MCAP_MAGIC, RECORDING, STATUS_KEY, STORAGES, BagWriter  # noqa: F401
