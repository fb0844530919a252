"""Stand-in for launch.event_handlers (see ../README.md)."""


class OnProcessExit:
    def __init__(self, *, target_action=None, on_exit, **kwargs):
        self.target_action, self.on_exit, self.kwargs = target_action, on_exit, kwargs
