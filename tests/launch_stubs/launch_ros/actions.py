"""Stand-in for launch_ros.actions (see ../README.md)."""
from launch.actions import check_execute_process_kwargs


class Node:
    def __init__(self, *, executable, package=None, name=None, namespace=None, exec_name=None,
                 parameters=None, remappings=None, ros_arguments=None, arguments=None, **kwargs):
        check_execute_process_kwargs(kwargs)
        self.executable, self.package, self.name, self.namespace = executable, package, name, namespace
        self.parameters, self.remappings = parameters, remappings
        self.ros_arguments, self.arguments, self.kwargs = ros_arguments, arguments, kwargs
