"""One config style: frozen dataclasses that share ``from_dict`` / ``to_dict`` / ``load`` / ``replace``
and declare their constraints (as scikit-learn's ``_param_validation`` does).

A config class subclasses :class:`Config`, is a ``@dataclass(frozen=True)`` and lists its rules in
``_constraints``, a mapping of field name -> constraint (:class:`Interval`, :class:`Options`,
:class:`Pair`, :class:`Tuple`, :class:`Instance`, or a tuple of them, any of which may pass).
Every instance is validated when it is made, so a config that exists is a valid one, and the error
names the field::

    @dataclass(frozen=True)
    class SVMConfig(Config):
        C: float = 0.001
        _constraints: ClassVar = {"C": Interval(float, 0, None, closed="neither")}

Nested configs (a field whose default is a :class:`Config`) are built from dicts by
:meth:`Config.from_dict`; JSON lists become tuples where the field's default is a tuple. A nested
config's error names the path from the outer config once, in the outer config's words ("field
'grid.ratios': ...", not "grid: grid.ratios: ..."): errors made by :meth:`Config._invalid` carry
their field and what was wrong, so each enclosing config can name the path again.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar

from .errors import InputError


@dataclass(frozen=True)
class Interval:
    """A number of ``type`` (int or float; bools are refused) within ``[low, high]``.

    ``closed``: "both", "left", "right" or "neither"; ``None`` bounds are open-ended. Floats must be
    finite. ``unit`` (e.g. "px") is shown in messages.
    """

    type: type
    low: float | None = None
    high: float | None = None
    closed: str = "both"
    unit: str = ""

    def check(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, Integral if self.type is int else Real):
            return False
        if self.type is float and not math.isfinite(value):  # type: ignore[arg-type]
            return False
        open_low = self.closed in ("right", "neither")
        open_high = self.closed in ("left", "neither")
        v: Any = value  # a Real: comparable with the bounds
        if self.low is not None and (v < self.low or (open_low and v == self.low)):
            return False
        return self.high is None or not (v > self.high or (open_high and v == self.high))

    def __str__(self) -> str:
        name = "an integer" if self.type is int else "a finite number"
        unit = f" ({self.unit})" if self.unit else ""
        if self.low is None and self.high is None:
            return name + unit
        left = "[" if self.closed in ("both", "left") else "("
        right = "]" if self.closed in ("both", "right") else ")"
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        return f"{name} in {left}{lo}, {hi}{right}{unit}"


@dataclass(frozen=True)
class Options:
    """One of ``values``."""

    values: tuple

    def check(self, value) -> bool:
        return any(value == v and type(value) is type(v) for v in self.values)

    def __str__(self) -> str:
        return "one of " + ", ".join(repr(v) for v in self.values)


@dataclass(frozen=True)
class Instance:
    """An instance of ``types`` (``None`` allowed when ``None`` is among them)."""

    types: tuple

    def check(self, value) -> bool:
        return any(value is None if t is None else isinstance(value, t) for t in self.types)

    def __str__(self) -> str:
        names = ["None" if t in (None, type(None)) else t.__name__ for t in self.types]
        return "None" if names == ["None"] else "a " + " or ".join(names)


@dataclass(frozen=True)
class Pair:
    """A (low, high) pair of numbers, each passing ``item``, with low <= high."""

    item: Interval

    def check(self, value) -> bool:
        return (isinstance(value, tuple) and len(value) == 2 and all(self.item.check(v) for v in value)
                and value[0] <= value[1])

    def __str__(self) -> str:
        return f"(low, high) with low <= high, each {self.item}"


@dataclass(frozen=True)
class Tuple:
    """A tuple of ``n`` values, each passing ``item`` (e.g. an image size (W, H))."""

    item: Interval
    n: int
    what: str = ""

    def check(self, value) -> bool:
        return isinstance(value, tuple) and len(value) == self.n and all(self.item.check(v) for v in value)

    def __str__(self) -> str:
        return f"{self.what or f'{self.n} values'}, each {self.item}"


def _describe(rule) -> str:
    return " or ".join(str(r) for r in rule) if isinstance(rule, tuple) else str(rule)


def _passes(rule, value) -> bool:
    return any(r.check(value) for r in rule) if isinstance(rule, tuple) else rule.check(value)


class Config:
    """Base of the toolkit's config classes (see the module docstring)."""

    _constraints: ClassVar[dict[str, Any]] = {}
    _section: ClassVar[str] = ""  # prefix of field names in messages, e.g. "viewpoints."
    # how a field is named in messages; {section} is _section, {name} the field's name
    _label_format: ClassVar[str] = "{section}{name}"

    def __post_init__(self) -> None:
        self._coerce()
        self.validate()

    def _coerce(self) -> None:
        """Normalise field values before validation (a subclass may extend it, calling super): nested
        configs given as dicts are built with their ``from_dict``, lists become tuples where the
        default is a tuple. The dataclass is frozen, so a
        subclass sets normalised values with ``object.__setattr__``."""
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, dict | list):
                default = _default(f)
                if isinstance(default, Config) and isinstance(value, dict):
                    with self._nested(f.name):
                        value = type(default).from_dict(value, self._label(f.name))
                    object.__setattr__(self, f.name, value)
                elif isinstance(default, tuple) and isinstance(value, list):
                    object.__setattr__(self, f.name, tuple(value))

    @classmethod
    def _label(cls, name: str) -> str:
        """How field ``name`` is named in error messages."""
        return cls._label_format.format(section=cls._section, name=name)

    def validate(self) -> None:
        """Check every declared constraint (and :meth:`_check`); raise InputError naming the field."""
        for name, rule in self._constraints.items():
            value = getattr(self, name)
            if not _passes(rule, value):
                raise self._invalid(name, _describe(rule), value)
        self._check()

    def _check(self) -> None:
        """Constraints between fields (a subclass overrides it, raising :meth:`_invalid`)."""

    def _invalid(self, name: str, expected: str, value: Any) -> InputError:
        """The error for field(s) ``name`` (e.g. "z_min/z_max") not being ``expected``."""
        return self._field_error(name, f"expected {expected}, got {value!r}")

    @classmethod
    def _field_error(cls, name: str, detail: str) -> InputError:
        """InputError "<field name's label>: <detail>" that remembers ``name`` and ``detail``, so that
        an enclosing config can name the whole path (:meth:`_nested`)."""
        exc = InputError(f"{cls._label(name)}: {detail}")
        exc.config_field, exc.config_detail = name, detail  # type: ignore[attr-defined]
        return exc

    @classmethod
    @contextmanager
    def _nested(cls, name: str) -> Iterator[None]:
        """Building the nested config of field ``name``: its field errors are named from here, the path
        once ("mask config: field 'superpixel.scale': ..."); the error keeps its class."""
        try:
            yield
        except InputError as exc:
            inner = getattr(exc, "config_field", None)
            if inner is None:
                raise
            path = f"{name}.{inner}"
            exc.args = (f"{cls._label(path)}: {exc.config_detail}", *exc.args[1:])  # type: ignore[attr-defined]
            exc.config_field = path  # type: ignore[attr-defined]
            raise

    # --------------------------------------------------------------------- (de)serialisation

    def to_dict(self) -> dict:
        """The fields as JSON-ready data (nested configs as dicts, tuples as lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, data: dict, source: str = "config"):
        """Build from a dict (as read from JSON): unknown fields are refused naming ``source``;
        nested configs come from dicts, lists become tuples where the default is a tuple. An invalid
        value's message is prefixed with ``source`` (a file, or where the dict came from)."""
        if not isinstance(data, dict):
            raise InputError(f"{source}: expected an object of {cls.__name__} fields, "
                             f"got {type(data).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise InputError(f"{source}: unknown field(s) {', '.join(unknown)}: expected some of "
                             f"{', '.join(sorted(fields))}")
        kwargs = {}
        for name, value in data.items():  # a nested config's dict is built by _coerce, which names it
            default = _default(fields[name])
            if isinstance(value, list) and (isinstance(default, tuple) or _tuple_typed(fields[name])):
                value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
            kwargs[name] = value
        try:
            return cls(**kwargs)
        except TypeError as exc:  # a nested value of the wrong shape
            raise InputError(f"{source}: {exc}") from None
        except InputError as exc:  # a bad value: say where it came from
            if source != "config" and not str(exc).startswith(source):
                exc.args = (f"{source}: {exc}", *exc.args[1:])  # keeps the error's class
            raise

    @classmethod
    def load(cls, path: str | os.PathLike):
        """Read a JSON file of fields (:func:`synthrgbd.imageio.read_json`) and :meth:`from_dict` it."""
        from .imageio import read_json

        return cls.from_dict(read_json(path, f"{cls.__name__} file"), str(path))

    def replace(self, **changes):
        """A copy with ``changes`` (validated like a new instance); nested configs may be given as dicts
        of the fields to change."""
        for name, value in list(changes.items()):
            current = getattr(self, name, None)
            if isinstance(current, Config) and isinstance(value, dict):
                with self._nested(name):
                    changes[name] = current.replace(**value)
        try:
            return dataclasses.replace(self, **changes)  # type: ignore[type-var]
        except TypeError as exc:
            raise InputError(f"{type(self).__name__}: {exc}") from None


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _tuple_typed(f: dataclasses.Field) -> bool:
    return str(f.type).replace(" ", "").startswith(("tuple", "tuple[")) or "tuple[" in str(f.type)
