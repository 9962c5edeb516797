"""The one exception type for bad input: the CLI prints its message and exits with code 2."""


class StudioError(ValueError):
    """Bad input from a user (unknown env id, wrong flag value, corrupt file, ...).

    The message must say what is wrong and, where possible, what to do instead.
    """
