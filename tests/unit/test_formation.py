"""Formation offsets: the paper's H_i value by value, and the generic shapes."""

import math

import numpy as np
import pytest

from vehicle.formation import SHAPES, UnknownShape, offsets


def test_yuan_v7_matches_section_1_3_value_by_value():
    r = 10.0
    s = math.sin(3 * math.pi / 4)  # 0.7071...
    c = math.cos(3 * math.pi / 4)  # -0.7071...
    expected = [
        [s * -3 * r, s * 0.5 * r, s * 3 * r],  # i = 1: sin(3pi/4) [r(1-4), 0.5r, r(4-1)]
        [s * -2 * r, s * 0.5 * r, s * 2 * r],  # i = 2
        [s * -1 * r, s * 0.5 * r, s * 1 * r],  # i = 3
        [0.0, s * 0.5 * r, 0.0],  # i = 4
        [c * -1 * r, c * 0.5 * r, c * -1 * r],  # i = 5: cos(3pi/4) [r(4-5), 0.5r, r(4-5)]
        [c * -2 * r, c * 0.5 * r, c * -2 * r],  # i = 6
        [c * -3 * r, c * 0.5 * r, c * -3 * r],  # i = 7
    ]
    h = offsets("yuan-v7", 7, r)
    np.testing.assert_allclose(h, expected, atol=1e-12)
    # spot values with the numbers written out
    np.testing.assert_allclose(h[0], [-21.2132034, 3.5355339, 21.2132034], atol=1e-6)
    np.testing.assert_allclose(h[6], [21.2132034, -3.5355339, 21.2132034], atol=1e-6)


def test_yuan_v7_needs_seven():
    with pytest.raises(ValueError, match="exactly 7"):
        offsets("yuan-v7", 6, 10)


@pytest.mark.parametrize("n", [1, 2, 5, 12, 30])
def test_generic_shapes_have_n_rows_and_distinct_slots(n):
    for name in ("line", "circle", "wedge", "grid"):
        h = offsets(name, n, 4.0)
        assert h.shape == (n, 3)
        if n > 1:
            d = np.linalg.norm(h[:, None] - h[None], axis=-1) + np.eye(n) * 1e9
            assert d.min() >= 4.0 * 0.7 - 1e-9, name  # no two slots closer than ~the unit


def test_line_and_circle_spacing():
    np.testing.assert_allclose(np.diff(offsets("line", 5, 3.0)[:, 1]), 3.0)
    h = offsets("circle", 8, 3.0)
    np.testing.assert_allclose(np.linalg.norm(h[1:] - h[:-1], axis=1), 3.0, atol=1e-12)


def test_unknown_shape_lists_valid_ones():
    with pytest.raises(UnknownShape) as e:
        offsets("triangle", 3, 1.0)
    for name in SHAPES:
        assert name in str(e.value)
