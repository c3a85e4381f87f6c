"""The tolerance helper of the cross-implementation tests (tests/_tolerance.py): it passes what it should and fails
with a message that names the worst element."""

from __future__ import annotations

import numpy as np
import pytest
from _tolerance import EPS, assert_close, ulp_distance


def test_ulp_distance_counts_representable_values():
    x = np.array([1.0, -1.0, 1e-300, 0.0, 5e-324, 3.0])
    up = np.nextafter(x, np.inf)
    assert ulp_distance(x, up).tolist() == [1] * 6
    assert ulp_distance(up, x).tolist() == [1] * 6  # symmetric
    assert int(ulp_distance(np.array(0.0), np.array(-0.0))) == 1
    assert int(ulp_distance(np.array(5e-324), np.array(-5e-324))) == 3  # across zero: −min, −0, +0, +min
    assert int(ulp_distance(np.array(1.0), np.array(1.0 + 4 * EPS))) == 4


def test_each_bound_alone_and_any_of_them():
    e = np.array([1.0, 1e-20, 1e6])
    a = np.nextafter(np.nextafter(e, np.inf), np.inf)  # each 2 ulps up: 4.4e-16, ~3e-36, 2.3e-10 absolute
    assert_close(a, e, atol=2.4e-10)
    assert_close(a, e, rtol=3 * EPS)  # 2 ulps are at most 2 eps relative
    assert_close(a, e, ulps=2)
    with pytest.raises(AssertionError, match="3 of 3 elements"):
        assert_close(a, e, ulps=1)
    with pytest.raises(AssertionError, match="1 of 3 elements"):
        assert_close(a, e, atol=1e-15)  # only the 1e6 element fails
    assert_close(a, e, atol=1e-15, rtol=1e-14)  # it meets the relative bound: either bound suffices
    # per-element absolute tolerance, broadcast over rows
    assert_close(np.array([[1.0, 2.0], [3.0, 4.5]]), np.array([[1.0, 2.0], [3.0, 4.0]]), atol=np.array([[0.0], [0.5]]))


def test_failure_message_names_the_worst_element():
    e = np.zeros((2, 3))
    a = e.copy()
    a[1, 2] = 3e-12
    with pytest.raises(AssertionError) as info:
        assert_close(a, e, atol=1e-12, what="offsets")
    msg = str(info.value)
    assert msg.startswith("offsets: 1 of 6 elements differ")
    assert "max abs diff 3.000e-12 at (1, 2): actual 3e-12, expected 0.0" in msg
    assert "max ulp diff" in msg and "max rel diff" in msg


def test_non_finite_values_must_match():
    e = np.array([np.nan, np.inf, -np.inf, 1.0])
    assert_close(e.copy(), e, ulps=0)
    with pytest.raises(AssertionError, match="non-finite mismatch: 1"):
        assert_close(np.array([np.nan, np.inf, np.inf, 1.0]), e, atol=1.0)
    with pytest.raises(AssertionError, match="non-finite mismatch: 1"):
        assert_close(np.array([np.nan, np.inf, -np.inf, np.nan]), e, atol=1.0)
    with pytest.raises(AssertionError, match="non-finite mismatch: 1"):
        assert_close(np.array([np.nan]), np.array([np.nan]), atol=1.0, equal_nan=False)


def test_a_tolerance_is_required_and_shapes_must_agree():
    with pytest.raises(ValueError, match="state a tolerance"):
        assert_close(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="rtol must be >= 0"):
        assert_close(np.zeros(3), np.zeros(3), rtol=-1.0)
    with pytest.raises(AssertionError, match=r"shapes differ: actual \(3,\), expected \(1, 3\)"):
        assert_close(np.zeros(3), np.zeros((1, 3)), atol=1.0)
