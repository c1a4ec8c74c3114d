"""One registry helper for every named, pluggable part of the package.

A `Registry` maps names to objects (camera presets, scale-policy factories, DSS tables, ROI proposers, detector
and VAE presets, synthetic recipes and sea conditions, histogram thresholds, smoothing filters, per-pixel VAE
errors, merge methods).
It is a `MutableMapping`, so the module-level registries (`CAMERAS`, `SCALE_POLICIES`, `PROPOSERS`, ...) still
read like the dicts they used to be (`name in CAMERAS`, `CAMERAS[name]`, `sorted(CAMERAS)`), and adds:

- `register(name, obj, overwrite=False)`: add an entry (also usable as a decorator, `@REG.register("name")`);
  an existing name is refused unless `overwrite=True`;
- `get(name)`: the entry, or one error format everywhere: `ValueError("<arg>: expected one of [...], got 'x'")`,
  where `<arg>` is the argument the user wrote (the registry's `arg`, or the `arg=` of the call);
- `names()`: the sorted names (what a command line offers as `choices`);
- `check(name)`: `name` itself if registered, else the error above.

Example:
    >>> COLOURS = Registry("colour")
    >>> COLOURS.register("red", (255, 0, 0))
    (255, 0, 0)
    >>> COLOURS.get("blue")
    Traceback (most recent call last):
    ...
    maritime_sod.registry.UnknownNameError: colour: expected one of ['red'], got 'blue'
"""
from __future__ import annotations

from collections.abc import MutableMapping
from typing import Any, Callable, Dict, Generic, Iterator, List, Mapping, Optional, TypeVar

__all__ = ["Registry", "UnknownNameError", "names"]

T = TypeVar("T")
_MISSING = object()

#: Every Registry created, by kind (for `names(kind)`).
_ALL: Dict[str, "Registry"] = {}


class UnknownNameError(ValueError, KeyError):
    """A name not in a registry: a `ValueError` (the project's error for bad arguments) that is also a `KeyError`
    (so mapping code such as `except KeyError` keeps working). The message is the plain text."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class Registry(MutableMapping, Generic[T]):
    """Named objects of one kind.

    Args:
        kind: what the entries are, singular ("camera", "scale policy"); used in messages and by `names(kind)`.
        items: initial entries.
        arg: argument name used in the unknown-name error (default: `kind` with spaces as underscores).
        check: optional `check(name, obj)` called by `register`; raises ValueError for an unfit object.
    """

    def __init__(self, kind: str, items: Optional[Mapping[str, T]] = None, *, arg: Optional[str] = None,
                 check: Optional[Callable[[str, Any], None]] = None, track: bool = True) -> None:
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"kind: expected a non-empty str, got {kind!r}")
        self.kind = kind
        self.arg = arg or kind.replace(" ", "_")
        self._check = check
        self._items: Dict[str, T] = {}
        for name, obj in dict(items or {}).items():
            self.register(name, obj)
        if track:
            _ALL[kind] = self

    # -- the helper's own API ------------------------------------------------------------------------------------

    def register(self, name: str, obj: Any = _MISSING, *, overwrite: bool = False) -> Any:
        """Add `obj` under `name` and return it; without `obj`, a decorator that registers what it decorates.

        Raises:
            ValueError: `name` is not a non-empty str, is taken (and not `overwrite`), or `check` refuses `obj`.
        """
        if not isinstance(name, str) or not name:
            raise ValueError(f"name: expected a non-empty str, got {name!r}")
        if obj is _MISSING:
            def decorator(o: Any) -> Any:
                return self.register(name, o, overwrite=overwrite)
            return decorator
        if name in self._items and not overwrite:
            raise ValueError(f"name: a {self.kind} named {name!r} is already registered (pass overwrite=True)")
        if self._check is not None:
            self._check(name, obj)
        self._items[name] = obj
        return obj

    def get(self, name: Any, default: Any = _MISSING, *, arg: Optional[str] = None) -> Any:
        """The entry called `name`.

        Args:
            name: the name.
            default: returned for an unknown name when given (Mapping.get semantics); without it an unknown name
                raises.
            arg: argument name for the error message (default: the registry's `arg`).

        Raises:
            UnknownNameError (a ValueError): `"<arg>: expected one of [...], got 'x'"`.
        """
        try:
            return self._items[name]
        except (KeyError, TypeError):
            if default is not _MISSING:
                return default
            raise self.error(name, arg) from None

    def check(self, name: Any, arg: Optional[str] = None) -> str:
        """`name` if it is registered, else the `get` error."""
        self.get(name, arg=arg)
        return name

    def names(self) -> List[str]:
        """The registered names, sorted."""
        return sorted(self._items)

    def error(self, name: Any, arg: Optional[str] = None) -> UnknownNameError:
        """The unknown-name error for `name` (not raised)."""
        return UnknownNameError(f"{arg or self.arg}: expected one of {self.names()}, got {name!r}")

    def copy(self) -> "Registry[T]":
        """An independent registry with the same kind, check and entries (not tracked by `names(kind)`)."""
        return Registry(self.kind, self._items, arg=self.arg, check=self._check, track=False)

    # -- Mapping protocol -----------------------------------------------------------------------------------------

    def __getitem__(self, name: str) -> T:
        return self.get(name)

    def __setitem__(self, name: str, obj: T) -> None:
        self.register(name, obj, overwrite=True)

    def __delitem__(self, name: str) -> None:
        if name not in self._items:
            raise self.error(name)
        del self._items[name]

    def __contains__(self, name: object) -> bool:
        try:
            return name in self._items
        except TypeError:
            return False

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, names={self.names()})"


#: Where each kind of registry lives (imported on demand by `names`).
HOMES: Dict[str, str] = {
    "camera": "maritime_sod.tiling.camera",
    "scale policy": "maritime_sod.tiling.scaling",
    "dss table": "maritime_sod.tiling.scaling",
    "box metric": "maritime_sod.tiling.boxes",
    "merge method": "maritime_sod.tiling.merge",
    "proposer": "maritime_sod.proposers",
    "detector preset": "maritime_sod.models.factory",
    "vae preset": "maritime_sod.vae.model",
    "recipe": "maritime_sod.data.synthetic.recipes",
    "sea condition": "maritime_sod.data.synthetic.sea",
    "histogram threshold": "maritime_sod.vae.thresholds",
    "smoothing": "maritime_sod.vae.roi",
    "pixel error": "maritime_sod.vae.scores",
}


def names(kind: str) -> List[str]:
    """Sorted names of the registry of `kind` (a key of `HOMES`: "camera", "scale policy", "proposer",
    "merge method", ...), importing the module that defines it; e.g. for a command line's `choices`.

    Raises:
        ValueError: no registry of that kind.
    """
    kind = kind.replace("_", " ") if isinstance(kind, str) else kind
    if kind not in _ALL and kind in HOMES:
        import importlib

        importlib.import_module(HOMES[kind])
    if kind not in _ALL:
        raise ValueError(f"kind: expected one of {sorted(set(HOMES) | set(_ALL))}, got {kind!r}")
    return _ALL[kind].names()
