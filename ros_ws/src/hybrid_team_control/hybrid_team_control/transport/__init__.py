"""Transport: ROS 2 message definitions and the two backends (rclpy, or native Cyclone DDS with
ROS 2's wire conventions). Nothing here imports rclpy or cyclonedds until it is used."""
from .idl import from_dict, message_type, to_dict
from .node import BackendUnavailable, create_node, select_backend, shutdown
from .qos import CLOCK, CLOCK_PUBLISHER, LATCHED, STATE, STREAM, QosProfile

__all__ = ["create_node", "shutdown", "select_backend", "BackendUnavailable", "message_type", "to_dict",
           "from_dict", "QosProfile", "STATE", "STREAM", "LATCHED", "CLOCK", "CLOCK_PUBLISHER"]
