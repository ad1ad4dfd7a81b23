"""auvbridge's pure autopilot core: vehicle model, control laws, references.

Nothing in this package opens a socket or a file, reads the wall clock or an
environment variable, or keeps global state: time and configuration come in as
arguments. ``sitl`` (the plant) and ``drivers`` (links, logs, command line)
build on it; it imports neither.
"""

__version__ = "0.1.0"
