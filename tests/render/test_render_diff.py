"""Image-diff: the block test's own properties, and the committed references: a re-render with
another seed passes; a changed BSDF, a missing texture and a moved camera each fail."""
from __future__ import annotations

import numpy as np
import pytest

from render.fixtures import write_torn_fixture
from render.imagediff import compare, read_rgba
from render.references import FIXTURES, reference_path, render_shot
from tests.conftest import run_cli, scene_with


def _noisy(seed: int, offset: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mean = np.linspace(0.1, 1.0, 48 * 64).reshape(48, 64, 1) * np.ones(4)
    sigma = 0.05 + 0.2 * mean  # heteroscedastic, like Monte Carlo noise
    return mean + offset + sigma * rng.standard_normal(mean.shape)


def test_independent_noise_passes_and_small_uniform_offset_fails():
    for seed in range(5):
        assert compare(_noisy(2 * seed), _noisy(2 * seed + 1)).passed
    assert not compare(_noisy(0), _noisy(1, offset=0.02)).passed


def test_identical_images_pass_and_exact_change_fails():
    a = _noisy(0)
    assert compare(a, a).passed
    b = a.copy()
    b[8:16, 8:16, 1] += 0.3  # an 8x8 patch changed exactly (no noise in the difference)
    assert not compare(a, b).passed


def test_a_firefly_does_not_fail():
    a, b = _noisy(0), _noisy(1)
    b[20, 30, :3] += 50.0
    assert compare(a, b).passed


def _reference(shot: str, variant: str) -> np.ndarray:
    path = reference_path(shot, variant)
    if not path.exists():
        pytest.skip(f"no reference {path}; run `make references` on {variant}")
    return read_rgba(path)[0]


def _render(tmp_path, variant, shot="ref_torn", seed=None, fixture=None, **render):
    scene = scene_with(shot, render=render, simulation={} if seed is None else {"seed": seed})
    dest = tmp_path / f"{shot}_{len(list(tmp_path.iterdir()))}.exr"
    return read_rgba(render_shot(scene, shot, dest, variant=variant, fixture=fixture))[0]


@pytest.mark.parametrize("shot", list(FIXTURES))
def test_rerender_with_another_seed_matches_reference(variant, tmp_path, shot):
    result = compare(_render(tmp_path, variant, shot, seed=12345), _reference(shot, variant))
    assert result.passed, result.report()


@pytest.mark.parametrize("shot", list(FIXTURES))
def test_changed_bsdf_fails(variant, tmp_path, shot):
    candidate = _render(tmp_path, variant, shot, seed=12345, reflectance=(0.70, 0.69, 0.66))
    assert not compare(candidate, _reference(shot, variant)).passed


def test_missing_texture_fails(variant, tmp_path):
    """The torn shot with its alpha maps lost (ribbons fully opaque) fails."""
    def opaque(out, scene):
        write_torn_fixture(out, scene, alpha=lambda u, v: np.ones_like(u))

    candidate = _render(tmp_path, variant, "ref_torn", seed=12345, fixture=opaque)
    assert not compare(candidate, _reference("ref_torn", variant)).passed


@pytest.mark.parametrize("shot", list(FIXTURES))
def test_moved_camera_fails(variant, tmp_path, shot):
    """The camera 1 cm to the right (about 2 px) fails."""
    from render.assemble import camera

    cam = camera(scene_with(shot))
    moved = (cam.origin[0] + 0.01, cam.origin[1], cam.origin[2])
    target = (cam.target[0] + 0.01, cam.target[1], cam.target[2])
    candidate = _render(tmp_path, variant, shot, seed=12345, camera_position=moved, camera_target=target)
    assert not compare(candidate, _reference(shot, variant)).passed


def test_diff_cli_prints_figures_and_exit_code(variant, tmp_path):
    ref = reference_path("ref_flat", variant)
    if not ref.exists():
        pytest.skip("no reference")
    same = run_cli("render", "diff", ref, ref, timeout=60)
    other = run_cli("render", "diff", ref, reference_path("ref_torn", variant), timeout=60)
    assert same.returncode == 0 and same.stdout.startswith("PASS") and "Holm" in same.stdout
    assert other.returncode == 1 and other.stdout.startswith("FAIL")
