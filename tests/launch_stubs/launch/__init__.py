"""Stand-in for launch (see ../README.md)."""


class LaunchDescription:
    def __init__(self, initial_entities=None, *, deprecated_reason=None):
        self.entities = list(initial_entities or [])


class LaunchContext:
    """What OpaqueFunction functions and substitutions receive."""

    def __init__(self, launch_configurations=None):
        self.launch_configurations = dict(launch_configurations or {})
