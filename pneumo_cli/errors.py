"""Domain errors. Each renders as one line for the user; the CLI turns them into exit code 1."""


class PneumoError(Exception):
    """An error the user can fix; ``str(err)`` is the one line shown to them."""


class ProfileError(PneumoError):
    """A profile is malformed: the message names the file, the key and what was expected."""

    def __init__(self, source: str, key: str, message: str):
        self.source = source
        self.key = key
        self.message = message
        where = f"{source}: {key}: " if key else f"{source}: "
        super().__init__(where + message)


class PluginError(PneumoError):
    """A plugin could not be found, loaded or validated."""
