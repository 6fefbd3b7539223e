"""Perlin noise and turbulence (pipeline/texture/noise.py): lattice zeros, bounds, seeding, the literal sum."""
import numpy as np
import pytest

from pipeline.texture.noise import PERLIN_BOUND, noise_table, octaves_kept, perlin, turbulence, turbulence_grid


def test_perlin_is_zero_at_lattice_points():
    t = noise_table(7, 3, 0)
    i, j = np.meshgrid(np.arange(-300, 300, 7), np.arange(-260, 260, 5))
    assert np.all(perlin(i, j, t) == 0.0)
    # ...and not zero in between, so the assertion above is not vacuous.
    assert np.abs(perlin(i + 0.5, j + 0.25, t)).max() > 0.1


def test_perlin_is_bounded():
    t = noise_table(1, 0, 0)
    x, y = np.random.default_rng(0).uniform(-500, 500, (2, 1_000_000))
    n = perlin(x, y, t)
    assert np.all(np.abs(n) <= PERLIN_BOUND + 1e-6)
    assert np.abs(n).max() > 0.5 * PERLIN_BOUND  # uses most of its range


def test_perlin_is_reproducible_from_the_seed():
    x, y = np.random.default_rng(1).uniform(-50, 50, (2, 10_000))
    a = perlin(x, y, noise_table(5, 2, 1))
    assert np.array_equal(a, perlin(x, y, noise_table(5, 2, 1)))
    for other in ((6, 2, 1), (5, 3, 1), (5, 2, 0)):
        assert not np.allclose(a, perlin(x, y, noise_table(*other)), atol=1e-3)


def test_turbulence_equals_a_literal_per_point_sum():
    t = noise_table(2, 1, 0)
    pts = np.random.default_rng(2).uniform(-40, 40, (25, 2))
    octaves = 5
    expected = [sum(abs(float(perlin(np.array(x * 2 ** i), np.array(y * 2 ** i), t))) / 2 ** i
                    for i in range(octaves)) for x, y in pts]
    got = turbulence(pts[:, 0], pts[:, 1], t, octaves)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7)


def test_turbulence_grid_equals_pointwise_turbulence():
    t = noise_table(3, 4, 1)
    xs = np.sort(np.random.default_rng(3).uniform(-20, 60, 701))
    ys = np.linspace(-3.1, 2.7, 37)
    grid = turbulence_grid(xs, ys, t, 5)
    assert grid.shape == (37, 701) and grid.dtype == np.float32
    np.testing.assert_allclose(grid, turbulence(xs[None, :], ys[:, None], t, 5), atol=2e-6)


def test_turbulence_grid_texel_does_not_depend_on_grid_extent():
    t = noise_table(0, 0, 1)
    k = np.arange(-500, 3000)
    xs, ys = (k + 0.5) * 0.037, np.linspace(-1, 1, 20)
    full = turbulence_grid(xs, ys, t, 5)
    part = turbulence_grid(xs[700:1900], ys, t, 5)
    assert np.array_equal(full[:, 700:1900], part)


@pytest.mark.parametrize("period, texel, expected", [(4e-3, 25e-6, 5), (4e-3, 1e-3, 2), (4e-3, 2e-3, 1),
                                                      (4e-3, 3e-3, 0), (1e-3, 25e-6, 5)])
def test_octaves_finer_than_two_texels_are_dropped(period, texel, expected):
    n = octaves_kept(5, period, texel)
    assert n == expected
    if n:
        assert period / 2 ** (n - 1) >= 2 * texel
    if n < 5:
        assert period / 2 ** n < 2 * texel
