"""The paper BSDF: white furnace (albedo = R + T from either side, never above 1), its lobes, and
the R + T ≤ 1 guard."""
from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import render_rgba, scene_with
from render.errors import RenderError

R, T = (0.76, 0.75, 0.72), (0.21, 0.19, 0.16)
N = 200_000


def _bsdf(variant, r=R, t=T):
    import mitsuba as mi

    from render.paper import paper_bsdf, register

    mi.set_variant(variant)
    register()
    return mi.load_dict(paper_bsdf(r, t))


def _interaction(variant, cos_theta: float):
    import drjit as dr
    import mitsuba as mi

    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(float(np.sqrt(1 - cos_theta ** 2)), 0.0, float(cos_theta))
    return si


def _sampled_albedo(variant, bsdf, cos_theta: float, component: int | None = None) -> np.ndarray:
    """Mean sample weight over N stratified-random samples (= directional albedo)."""
    import mitsuba as mi

    if variant.startswith("scalar"):
        pytest.skip("vectorised furnace test needs a JIT variant")
    rng = np.random.default_rng(1)
    ctx = mi.BSDFContext()
    if component is not None:
        ctx.component = component
    si = _interaction(variant, cos_theta)
    u = rng.random((3, N))
    _, weight = bsdf.sample(ctx, si, mi.Float(u[0]), mi.Point2f(u[1], u[2]))
    return np.array(weight).reshape(3, N).mean(axis=1)


@pytest.mark.parametrize("cos_theta", [0.9, 0.3, -0.5])
def test_white_furnace_albedo_is_reflectance_plus_transmittance(variant, cos_theta):
    bsdf = _bsdf(variant)
    albedo = _sampled_albedo(variant, bsdf, cos_theta)
    np.testing.assert_allclose(albedo, np.add(R, T), rtol=5e-3)
    assert np.all(albedo <= 1.0)


def test_lobes_reflect_r_and_transmit_t_from_both_faces(variant):
    bsdf = _bsdf(variant)
    for cos_theta in (0.7, -0.7):
        np.testing.assert_allclose(_sampled_albedo(variant, bsdf, cos_theta, component=0), R, rtol=5e-3)
        np.testing.assert_allclose(_sampled_albedo(variant, bsdf, cos_theta, component=1), T, rtol=5e-3)


def test_eval_integrates_to_albedo_and_matches_pdf(variant):
    """∫ f |cos| dω over the sphere by uniform sampling = R + T; sample() agrees with eval()/pdf()."""
    import mitsuba as mi

    if variant.startswith("scalar"):
        pytest.skip("vectorised furnace test needs a JIT variant")
    bsdf = _bsdf(variant)
    rng = np.random.default_rng(2)
    u = rng.random((2, N))
    wo = mi.warp.square_to_uniform_sphere(mi.Point2f(u[0], u[1]))
    ctx, si = mi.BSDFContext(), _interaction(variant, 0.6)
    value, pdf = bsdf.eval_pdf(ctx, si, wo)
    integral = np.array(value).reshape(3, N).mean(axis=1) * 4 * np.pi
    np.testing.assert_allclose(integral, np.add(R, T), rtol=1e-2)
    assert abs(np.array(pdf).mean() * 4 * np.pi - 1.0) < 1e-2  # the pdf integrates to 1
    bs, weight = bsdf.sample(ctx, si, mi.Float(u[0]), mi.Point2f(u[1], rng.random(N)))
    value_s, pdf_s = bsdf.eval_pdf(ctx, si, bs.wo)
    np.testing.assert_allclose(np.array(bs.pdf), np.array(pdf_s), rtol=1e-5)
    np.testing.assert_allclose(np.array(weight), np.array(value_s) / np.array(pdf_s), rtol=1e-4)


def test_white_furnace_render_sheet_shows_r_plus_t(variant, tmp_path):
    """A flat sheet in a uniform environment of radiance 1 (no lights) has radiance R + T exactly;
    with R + T = 1 it vanishes into the environment (never brighter)."""
    from render.fixtures import write_flat_fixture

    for r, t in ((R, T), ((0.8, 0.7, 0.5), (0.2, 0.3, 0.5))):
        scene = scene_with("ref_flat", render={"key_light": 0.0, "back_light": 0.0, "background": (1.0, 1.0, 1.0),
                                               "reflectance": r, "transmittance": t, "spp": 16})
        write_flat_fixture(tmp_path / str(r), scene)
        rgba = render_rgba(scene, tmp_path / str(r), variant)
        centre = rgba[16:32, 20:44, :3].reshape(-1, 3).mean(axis=0)
        np.testing.assert_allclose(centre, np.add(r, t), rtol=1e-2)
        assert np.all(centre <= 1.0 + 5e-3)


def test_albedo_above_one_is_refused():
    from render.paper import paper_bsdf

    with pytest.raises(RenderError, match="sum to at most 1"):
        paper_bsdf((0.8, 0.8, 0.8), (0.3, 0.1, 0.1))
