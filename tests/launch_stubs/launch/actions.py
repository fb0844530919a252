"""Stand-in for launch.actions (see ../README.md)."""


class Action:
    def __init__(self, **kwargs):
        self.kwargs = kwargs


class DeclareLaunchArgument(Action):
    def __init__(self, name, *, default_value=None, description=None, choices=None, **kwargs):
        super().__init__(**kwargs)
        self.name, self.default_value, self.description, self.choices = name, default_value, description, choices


class OpaqueFunction(Action):
    def __init__(self, *, function, args=None, kwargs=None, **left_over_kwargs):
        super().__init__(**left_over_kwargs)
        self.function, self.args, self.fkwargs = function, list(args or []), dict(kwargs or {})


class RegisterEventHandler(Action):
    def __init__(self, event_handler, **kwargs):
        super().__init__(**kwargs)
        self.event_handler = event_handler


class Shutdown(Action):
    def __init__(self, *, reason="reason not given", **kwargs):
        super().__init__(**kwargs)
        self.reason = reason


class IncludeLaunchDescription(Action):
    def __init__(self, launch_description_source, *, launch_arguments=None, **kwargs):
        super().__init__(**kwargs)
        self.source, self.launch_arguments = launch_description_source, list(launch_arguments or [])


_EXECUTE_PROCESS_KWARGS = {"output", "additional_env", "respawn", "respawn_delay", "respawn_max_retries",
                           "sigterm_timeout", "sigkill_timeout", "emulate_tty", "on_exit", "cwd", "env",
                           "shell", "prefix", "log_cmd", "cached_output", "name"}


def check_execute_process_kwargs(kwargs):
    unknown = set(kwargs) - _EXECUTE_PROCESS_KWARGS
    if unknown:
        raise TypeError(f"ExecuteProcess got unexpected keyword arguments {sorted(unknown)}")
