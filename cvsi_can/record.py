"""The value type of the core's per-tick states.

The core builds a handful of small immutable states every tick (filter states, the
classifier's memory, the step's context).  They are plain classes deriving from
:class:`Record` with ``Final`` attributes rather than frozen dataclasses or NamedTuples
because the core is compiled with mypyc (docs/ARCHITECTURE.md, "Compiled core"), and mypyc
turns a plain class into a C struct with unboxed float fields, while a dataclass keeps the
``__init__`` the dataclasses module generates at run time.  Measured with mypyc on this
machine, building a three-float state: plain class 63 ns, NamedTuple 677 ns, frozen
dataclass 1130 ns.

``Final`` makes mypy reject any assignment to a field after ``__init__``: the states are as
immutable as a frozen dataclass's, checked statically instead of at run time.  A record
compares, hashes and prints by its fields (``_fields``, in ``__init__`` order), as a frozen
dataclass would.
"""

from __future__ import annotations

from typing import ClassVar

__all__ = ["Record"]


class Record:
    """Base class: equality, hash and repr by the fields named in ``_fields``.

    NaN (the core's "unknown") equals NaN here: a compiled core boxes a new float object for
    every value it returns, so the identity shortcut that makes ``(nan,) == (nan,)`` true for
    one shared NaN object in pure Python does not exist there, and two runs giving the very
    same outputs must compare equal in both.
    """

    _fields: ClassVar[tuple[str, ...]] = ()

    def _values(self) -> tuple[object, ...]:
        return tuple([getattr(self, name) for name in self._fields])

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        assert isinstance(other, Record)
        # NaN is the only value unequal to itself
        return all(a == b or (a != a and b != b) for a, b in zip(self._values(), other._values(), strict=True))

    def __hash__(self) -> int:
        # hash(nan) depends on the object (Python >= 3.10): hash every NaN alike
        return hash(tuple([_NAN_KEY if v != v else v for v in self._values()]))

    def __repr__(self) -> str:
        args = ", ".join(f"{name}={getattr(self, name)!r}" for name in self._fields)
        return f"{type(self).__name__}({args})"


_NAN_KEY = "nan"
