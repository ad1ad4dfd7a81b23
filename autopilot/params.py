"""Named, bounded tuning parameters: the core half of the MAVLink parameter protocol.

A :class:`ParamDef` says what a parameter may be (bounds, integer or real, unit); a
:class:`Params` holds one value per definition, in the definitions' order (that order is
the MAVLink ``param_index``). Every change goes through :meth:`Params.set`, which refuses
unknown names, NaN and infinities, values outside ``[min, max]`` and fractions for integer
parameters, keeping the old value. Values are float64 here; the float32 of the wire is the
driver's business (:mod:`drivers.mavlink.params_protocol`).

Text in ArduPilot's ``.parm`` format (``NAME,VALUE`` per line) is written by
:meth:`Params.to_text` and read by :meth:`Params.load_text`; reading and writing the file
itself is done at the edge (the core does no I/O).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from autopilot.errors import ConfigError

#: MAVLink's ``param_id`` is char[16]: no terminator needed when all 16 are used.
MAX_NAME_LENGTH = 16
_FIRST_CHARS = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
_NAME_CHARS = _FIRST_CHARS | frozenset("0123456789_")


class ParamError(ConfigError):
    """A parameter definition, name or value is refused.

    ``reason`` is the message without the source and key prefixes (short enough for a
    MAVLink STATUSTEXT once the name is put in front).
    """

    def __init__(self, message: str, *, source: str | None = None, key: str | None = None):
        self.reason = message
        super().__init__(message, source=source, key=key)


class UnknownParamError(ParamError, KeyError):
    """No parameter has this name (a :class:`KeyError` too, for mapping-style callers)."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return ValueError.__str__(self)


def check_name(name: object) -> str:
    """``name`` if it is a valid parameter name: 1..16 of ``A-Z 0-9 _``, starting with a letter."""
    if not isinstance(name, str):
        raise ParamError(f"parameter name must be a str, got {type(name).__name__}")
    if not 1 <= len(name) <= MAX_NAME_LENGTH:
        raise ParamError(f"must be 1..{MAX_NAME_LENGTH} characters, got {len(name)}", key=name or repr(name))
    if name[0] not in _FIRST_CHARS or not set(name) <= _NAME_CHARS:
        raise ParamError("must be A-Z, 0-9 and _, starting with a letter", key=name)
    return name


def _real(value: object, name: str, what: str) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ParamError(f"{what} must be a number, got {value!r}", key=name) from exc
    if not math.isfinite(number):
        raise ParamError(f"{what} must be finite, got {number!r}", key=name)
    return number


def _show(value: float) -> str:
    return str(int(value)) if value.is_integer() and abs(value) < 2**53 else repr(value)


@dataclass(frozen=True)
class ParamDef:
    """One parameter: its name, default and closed range ``[min, max]`` (in ``unit``).

    ``integer`` parameters take only integral values (sent as MAVLink INT32 by the driver).
    Bounds and default are stored as floats.
    """

    name: str
    default: float
    min: float
    max: float
    integer: bool = False
    description: str = ""
    unit: str = ""

    def __post_init__(self) -> None:
        name = check_name(self.name)
        low = _real(self.min, name, "min")
        high = _real(self.max, name, "max")
        default = _real(self.default, name, "default")
        if low > high:
            raise ParamError(f"min {_show(low)} is above max {_show(high)}", key=name)
        if not low <= default <= high:
            raise ParamError(f"default {_show(default)} is outside [{_show(low)}, {_show(high)}]", key=name)
        if self.integer and not default.is_integer():
            raise ParamError(f"default {default!r} of an integer parameter is not integral", key=name)
        object.__setattr__(self, "min", low)
        object.__setattr__(self, "max", high)
        object.__setattr__(self, "default", default)
        object.__setattr__(self, "integer", bool(self.integer))

    def check(self, value: object) -> float:
        """``value`` as the float this parameter would store; :class:`ParamError` if refused."""
        number = _real(value, self.name, "value")
        if number < self.min:
            raise ParamError(f"{_show(number)} below min {_show(self.min)}", key=self.name)
        if number > self.max:
            raise ParamError(f"{_show(number)} above max {_show(self.max)}", key=self.name)
        if self.integer and not number.is_integer():
            raise ParamError(f"{number!r} is not an integer", key=self.name)
        return number


class Params:
    """The current value of each defined parameter, in the definitions' (stable) order.

    ``revision`` counts the changes: it grows by one on every :meth:`set` that changes a
    value (and on a :meth:`reset` that changes any), so that a caller can tell cheaply
    whether anything needs saving or re-reading.
    """

    def __init__(self, defs: Sequence[ParamDef]):
        defs = tuple(defs)
        index: dict[str, int] = {}
        for i, definition in enumerate(defs):
            if not isinstance(definition, ParamDef):
                raise ParamError(f"definition {i} is a {type(definition).__name__}, not a ParamDef")
            if definition.name in index:
                raise ParamError("is defined twice", key=definition.name)
            index[definition.name] = i
        self._defs = defs
        self._index = index
        self._values = [d.default for d in defs]
        self.revision = 0

    # --- lookup ---------------------------------------------------------------------------

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self._defs)

    @property
    def count(self) -> int:
        return len(self._defs)

    def __len__(self) -> int:
        return len(self._defs)

    def index(self, name: str) -> int:
        """The position of ``name`` (its MAVLink ``param_index``)."""
        try:
            return self._index[name]
        except (KeyError, TypeError):  # TypeError: an unhashable name
            raise UnknownParamError("no such parameter", key=str(name)) from None

    def definition(self, name: str) -> ParamDef:
        return self._defs[self.index(name)]

    def __getitem__(self, name: str) -> float:
        return self._values[self.index(name)]

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._index

    def get(self, name: str, default: float | None = None) -> float | None:
        return self._values[self._index[name]] if name in self else default

    def items(self) -> list[tuple[str, float]]:
        return [(d.name, v) for d, v in zip(self._defs, self._values)]

    def by_index(self, i: int) -> tuple[str, float]:
        """``(name, value)`` of the parameter at position ``i`` (no negative indexing)."""
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(self._defs):
            raise ParamError(f"index {i!r} is outside 0..{len(self._defs) - 1}")
        return self._defs[i].name, self._values[i]

    # --- changes --------------------------------------------------------------------------

    def set(self, name: str, value: object) -> float:
        """Store ``value`` (coerced to float) and return it.

        Raises :class:`ParamError` (the old value stays) for an unknown name, NaN or
        infinity, a value outside ``[min, max]`` or a fraction for an integer parameter.
        """
        i = self.index(name)
        number = self._defs[i].check(value)
        if number != self._values[i]:
            self._values[i] = number
            self.revision += 1
        return number

    def reset(self) -> None:
        """Every parameter back to its default."""
        defaults = [d.default for d in self._defs]
        if defaults != self._values:
            self._values = defaults
            self.revision += 1

    # --- .parm text -----------------------------------------------------------------------

    def to_text(self, *, header: str | None = "auvbridge parameters") -> str:
        """ArduPilot ``.parm`` text: ``NAME,VALUE`` per line, in order.

        Real values are written with ``repr`` (read back bit for bit), integer parameters
        without decimals. ``header`` (if any) becomes a leading ``# `` comment line.
        """
        lines = [f"# {header}"] if header else []
        for d, value in zip(self._defs, self._values):
            lines.append(f"{d.name},{int(value) if d.integer else repr(value)}")
        return "\n".join(lines) + "\n"

    def load_text(self, text: str, *, source: str | None = None) -> list[str]:
        """Apply the ``NAME,VALUE`` (or ``NAME VALUE``, ``NAME<tab>VALUE``) lines of ``text``.

        Blank lines and ``#`` comments are skipped. A line with an unknown name or a refused
        value does not stop the others: it is left out and described in the returned list
        (``"<source>:<line>: ..."``); an empty list means every line was applied.
        """
        where = source or "<text>"
        problems: list[str] = []
        for lineno, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            fields = _split(line)
            if fields is None:
                problems.append(f"{where}:{lineno}: expected NAME,VALUE, got {line!r}")
                continue
            name, value = fields
            if name not in self:
                problems.append(f"{where}:{lineno}: unknown parameter {name!r}")
                continue
            try:
                self.set(name, value)
            except ParamError as exc:
                problems.append(f"{where}:{lineno}: {name}: {exc.reason}")
        return problems

    def __repr__(self) -> str:
        return f"Params({self.count} parameters, revision {self.revision})"


def _split(line: str) -> tuple[str, str] | None:
    parts = [f.strip() for f in (line.split(",") if "," in line else line.split())]
    if len(parts) != 2 or not all(parts):
        return None
    return parts[0], parts[1]
