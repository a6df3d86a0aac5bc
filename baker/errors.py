"""The exceptions baker raises.

Every message starts with the stage (``load:``, ``unwrap:`` ...) and names the file, the place in
it and the sizes involved, so that a pipeline log line is enough to act on.
"""


class BakeError(Exception):
    """Base of every error baker raises on purpose. The CLI maps it to exit status 2."""

    def __init__(self, stage: str, message: str):
        self.stage = stage
        super().__init__(f"{stage}: {message}")


class InputError(BakeError):
    """The input file is malformed, unsupported or unsafe."""


class SettingsError(BakeError):
    """A setting is out of its range or contradicts another."""


class OutputError(BakeError):
    """The output could not be written (read-only folder, full disk ...)."""
