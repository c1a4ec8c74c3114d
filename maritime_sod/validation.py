"""Argument checks for the public boundaries of the package: one place, one message format.

Every check raises `ValueError` whose message names the argument the user wrote and shows the expected and the
actual value, `f"{name}: expected {what}, got {value!r}"`, e.g. `"altitude_m: expected a positive finite number,
got -5"`. Checks return the value converted to the plain Python type (`int`, `float`), so a call site reads
`tile = check_int("tile_size", tile_size, minimum=1)`.

Where checks belong: at the public entry points (constructors, functions a user calls), on Python scalars and on
shapes, which cost nothing. Value checks on tensors (`check_boxes`, the float range check of
`maritime_sod.data.image.to_float_image`: a row sample by default, every value with `validate="full"`) read the
data and, on a GPU, force a device-to-host synchronisation: they run once per public call, never inside the
per-tile or per-image loops of the inference core, and the pipelines that already hold checked tensors pass
`validate=False` to the functions they compose.

Type tests (no exception): `is_int` (Python or numpy integer, not bool), `is_real` (real number, not bool),
`is_number` (finite real number).
"""
from __future__ import annotations

import math
import numbers
from typing import Any, Optional, Sequence

__all__ = ["is_int", "is_real", "is_number", "check_int", "check_positive_int", "check_number", "check_positive",
           "check_fraction",
           "check_choice", "check_bool", "check_fov_deg"]


def is_int(value: Any) -> bool:
    """True for a Python or numpy integer (bool excluded)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """True for a Python or numpy real number, int or float (bool excluded); NaN and inf included."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """True for a finite real number (bool excluded)."""
    return is_real(value) and math.isfinite(value)


def _fail(name: str, what: str, value: Any, prefix_none: bool) -> ValueError:
    return ValueError(f"{name}: expected {'None or ' if prefix_none else ''}{what}, got {value!r}")


def check_int(name: str, value: Any, minimum: Optional[int] = None, maximum: Optional[int] = None, *,
              allow_none: bool = False, what: Optional[str] = None) -> Optional[int]:
    """`value` as an int, checked to be an integer (Python or numpy, not bool) in `[minimum, maximum]`.

    Args:
        name: the argument's name, for the message.
        minimum, maximum: inclusive bounds (None: unbounded).
        allow_none: accept None (returned as is).
        what: the expected value in words, used verbatim (default "an int", "an int >= {minimum}",
            "an int in [a, b]", prefixed with "None or " when `allow_none`).
    """
    if value is None and allow_none:
        return None
    ok = is_int(value) and (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
    if not ok:
        if what is not None:
            raise _fail(name, what, value, False)
        if what is None:
            if minimum is not None and maximum is not None:
                what = f"an int in [{minimum}, {maximum}]"
            elif minimum is not None:
                what = f"an int >= {minimum}"
            elif maximum is not None:
                what = f"an int <= {maximum}"
            else:
                what = "an int"
        raise _fail(name, what, value, allow_none)
    return int(value)


def check_positive_int(name: str, value: Any, *, allow_none: bool = False, what: Optional[str] = None
                       ) -> Optional[int]:
    """`value` as an int, checked to be an integer >= 1 (sizes, counts); message "a positive int" (or `what`)."""
    if what is None:
        what = "None or a positive int" if allow_none else "a positive int"
    return check_int(name, value, minimum=1, allow_none=allow_none, what=what)


def check_number(name: str, value: Any, low: Optional[float] = None, high: Optional[float] = None, *,
                 low_open: bool = False, high_open: bool = False, finite: bool = True, allow_none: bool = False,
                 what: Optional[str] = None) -> Optional[float]:
    """`value` as a float, checked to be a real number (int or float, not bool) within the bounds.

    Args:
        name: the argument's name, for the message.
        low, high: bounds (None: unbounded); inclusive unless `low_open` / `high_open`. NaN never passes.
        finite: refuse inf (and NaN) even without bounds.
        allow_none: accept None (returned as is).
        what: the expected value in words, used verbatim (default e.g. "a finite number",
            "a finite number >= 0", "a number in (0, 1]", prefixed with "None or " when `allow_none`).
    """
    if value is None and allow_none:
        return None
    ok = is_real(value) and not math.isnan(value) and (not finite or math.isfinite(value))
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        if what is not None:
            raise _fail(name, what, value, False)
        if what is None:
            if low is not None and high is not None:
                what = f"a number in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
            elif low is not None:
                what = f"{'a finite number' if finite else 'a number'} {'>' if low_open else '>='} {low}"
            elif high is not None:
                what = f"{'a finite number' if finite else 'a number'} {'<' if high_open else '<='} {high}"
            else:
                what = "a finite number" if finite else "a number"
        raise _fail(name, what, value, allow_none)
    return float(value)


def check_positive(name: str, value: Any, *, allow_none: bool = False,
                   what: str = "a positive finite number") -> Any:
    """A positive finite number (returned as given, int or float), or a real tensor of them (one value check:
    a host synchronisation on a GPU tensor, so use it at public boundaries only)."""
    if value is None and allow_none:
        return None
    import torch

    if isinstance(value, torch.Tensor):
        if value.is_complex() or value.dtype == torch.bool:
            raise ValueError(f"{name}: expected a real-valued tensor, got dtype {value.dtype}")
        bad = ~(torch.isfinite(value) & (value > 0)) if value.is_floating_point() else ~(value > 0)
        if bool(bad.any()):
            raise ValueError(f"{name}: expected positive finite values, got {value[bad].flatten()[0].item()}")
        return value
    if not (is_number(value) and value > 0):
        raise _fail(name, what, value, False)
    return value


def check_fraction(name: str, value: Any, *, allow_none: bool = False, what: str = "a float in [0, 1]"
                   ) -> Optional[float]:
    """A number in [0, 1], as a float."""
    return check_number(name, value, 0.0, 1.0, allow_none=allow_none, what=what)


def check_choice(name: str, value: Any, choices: Sequence[Any]) -> Any:
    """`value` if it is one of `choices` (for names in a registry use `Registry.get` / `Registry.check`)."""
    try:
        ok = value in choices
    except TypeError:
        ok = False
    if not ok:
        raise ValueError(f"{name}: expected one of {list(choices)}, got {value!r}")
    return value


def check_bool(name: str, value: Any) -> bool:
    """A bool (numpy bools included)."""
    try:
        import numpy as np

        if isinstance(value, np.bool_):
            return bool(value)
    except ImportError:  # pragma: no cover - numpy is a dependency
        pass
    if not isinstance(value, bool):
        raise ValueError(f"{name}: expected a bool, got {value!r}")
    return value


def check_fov_deg(name: str, value: Any) -> float:
    """A field of view in degrees in (0, 180), as a float."""
    return check_number(name, value, 0.0, 180.0, low_open=True, high_open=True,
                        what="a field of view in degrees in (0, 180)")
