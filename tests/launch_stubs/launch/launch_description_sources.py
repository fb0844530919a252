"""Stand-in for launch.launch_description_sources (see ../README.md)."""


class PythonLaunchDescriptionSource:
    def __init__(self, launch_file_path):
        self.location = launch_file_path
