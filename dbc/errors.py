"""Errors shared by every package: a bad spec, file or value a user or a peer supplied."""


class SpecError(ValueError):
    """A user-supplied spec (wind, controller, plant knob, file) is invalid.

    The message is one line that names the offending input and the problem; the CLI prints it
    and exits with status 2.
    """
