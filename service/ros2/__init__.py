"""ROS 2 on the same bus: the service's keys mapped to ROS 2 topics as rmw_zenoh carries them.

``pepper-pomdp ros2`` runs the ``Adapter``: ROS4HRI perception (and
naoqi_driver2's sensors) in as observations of a robot, the robot's commands,
results and belief snapshots out as ROS 2 messages, with no ROS 2 installed.
rosbags does the CDR and the type hashes (``types``); rmw_zenoh's wire rules
are in ``rmw``; what maps to what is configuration (``mapping``); ``bag``
writes recordings ROS 2 reads.
"""

from pepper_pomdp.ros2.adapter import CAUSES, Adapter, domain_id
from pepper_pomdp.ros2.bag import BagError, BagWriter
from pepper_pomdp.ros2.mapping import DEFAULT_CONFIG, Ros2Config, load_ros2_config
from pepper_pomdp.ros2.types import CdrError, UnknownTypeError, type_hash

__all__ = [
    "CAUSES",
    "DEFAULT_CONFIG",
    "Adapter",
    "BagError",
    "BagWriter",
    "CdrError",
    "Ros2Config",
    "UnknownTypeError",
    "domain_id",
    "load_ros2_config",
    "type_hash",
]
