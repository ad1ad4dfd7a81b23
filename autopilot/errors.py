"""The autopilot core's exceptions: one root, each also the matching builtin."""


class AuvbridgeError(Exception):
    """Root of every exception raised by auvbridge's own code."""


class ConfigError(AuvbridgeError, ValueError):
    """A configuration file or value is missing, malformed or out of range.

    The message names the file (when there is one), the key and what is allowed.
    """

    def __init__(self, message: str, *, source: str | None = None, key: str | None = None):
        self.source = source
        self.key = key
        where = ": ".join(part for part in (source, key) if part)
        super().__init__(f"{where}: {message}" if where else message)


class SingularityError(AuvbridgeError, ArithmeticError):
    """The Euler-angle kinematics are singular (pitch at ±90°)."""


class UnknownNameError(ConfigError, KeyError):
    """A plug-in (law, reference, allocator, link) was asked for by a name nobody registered."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return ValueError.__str__(self)
