"""Exception hierarchy of the emulator package."""


class EmulatorError(Exception):
    """Base class of every error raised by the emulator package."""


class ScenarioError(EmulatorError):
    """A scenario file has an unknown key, a missing key or a wrong type (the message names it)."""
