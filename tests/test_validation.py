"""maritime_sod.validation: the argument checks of the public boundaries."""
import math

import numpy as np
import pytest
import torch

from maritime_sod.validation import (check_bool, check_choice, check_fov_deg, check_fraction, check_int,
                                     check_number, check_positive, check_positive_int, is_int, is_number, is_real)


def test_type_tests():
    assert is_int(3) and is_int(np.int64(3)) and not is_int(True) and not is_int(3.0)
    assert is_real(2.5) and is_real(np.float32(1)) and is_real(float("nan")) and not is_real(False)
    assert is_number(1e9) and not is_number(float("inf")) and not is_number(float("nan")) and not is_number("1")


def test_check_int():
    assert check_int("n", np.int32(4), 1) == 4 and type(check_int("n", np.int32(4), 1)) is int
    assert check_int("n", None, 1, allow_none=True) is None
    for bad, msg in ((0, r"n: expected an int >= 1, got 0"), (2.0, r"n: expected an int >= 1, got 2.0"),
                     (True, r"n: expected an int >= 1, got True")):
        with pytest.raises(ValueError, match=msg):
            check_int("n", bad, 1)
    with pytest.raises(ValueError, match=r"n: expected an int in \[1, 3\], got 4"):
        check_int("n", 4, 1, 3)
    with pytest.raises(ValueError, match=r"n: expected None or an int >= 0, got -1"):
        check_int("n", -1, 0, allow_none=True)
    with pytest.raises(ValueError, match=r"^n: expected a count, got 'x'$"):
        check_int("n", "x", what="a count")
    with pytest.raises(ValueError, match=r"size: expected a positive int, got 0"):
        check_positive_int("size", 0)


def test_check_number():
    assert check_number("x", 3) == 3.0 and type(check_number("x", 3)) is float
    assert check_number("x", math.inf, finite=False) == math.inf
    for bad in (math.nan, math.inf, "1", None, True):
        with pytest.raises(ValueError, match=r"x: expected a finite number, got"):
            check_number("x", bad)
    with pytest.raises(ValueError, match=r"t: expected a number in \(0, 1\], got 0"):
        check_number("t", 0, 0, 1, low_open=True)
    assert check_number("t", 1, 0, 1, low_open=True) == 1.0
    with pytest.raises(ValueError, match=r"m: expected None or a finite number > 0, got -1"):
        check_number("m", -1, 0, low_open=True, allow_none=True)
    with pytest.raises(ValueError, match=r"f: expected a float in \[0, 1\], got 1.5"):
        check_fraction("f", 1.5)
    with pytest.raises(ValueError, match=r"hfov_deg: expected a field of view in degrees in \(0, 180\), got 180"):
        check_fov_deg("hfov_deg", 180)


def test_check_positive_scalars_and_tensors():
    assert check_positive("a", 2) == 2
    with pytest.raises(ValueError, match=r"a: expected a positive finite number, got 0"):
        check_positive("a", 0)
    t = torch.tensor([1.0, 2.0])
    assert check_positive("a", t) is t
    with pytest.raises(ValueError, match=r"a: expected positive finite values, got -3.0"):
        check_positive("a", torch.tensor([1.0, -3.0]))
    with pytest.raises(ValueError, match=r"a: expected a real-valued tensor, got dtype torch.bool"):
        check_positive("a", torch.tensor([True]))


def test_check_choice_and_bool():
    assert check_choice("mode", "drop", ("drop", "weight")) == "drop"
    with pytest.raises(ValueError, match=r"mode: expected one of \['drop', 'weight'\], got 'keep'"):
        check_choice("mode", "keep", ("drop", "weight"))
    with pytest.raises(ValueError, match=r"mode: expected one of \['drop'\], got \[1\]"):
        check_choice("mode", [1], ("drop",))
    assert check_bool("flag", np.bool_(True)) is True
    with pytest.raises(ValueError, match="flag: expected a bool, got 1"):
        check_bool("flag", 1)
