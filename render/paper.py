"""The paper BSDF: two-sided Lambertian reflection R plus Lambertian (diffuse) transmission T.

    f(wi, wo) = R / π   when wi and wo lie on the same side of the sheet,
                T / π   when they lie on opposite sides,

for either face (the sheet has no front or back), so the directional albedo is exactly R + T for
every incident direction and every RGB channel, and absorption is 1 − R − T ≥ 0 (energy conserving;
`paper_bsdf` rejects R + T > 1). Sampling picks reflection with probability
p = mean(R) / mean(R + T), then a cosine-weighted direction on the chosen side; the sample weight is
R / p or T / (1 − p), exact and free of variance in the direction.

Why a Python plugin: Mitsuba 3.9 ships no plain diffuse-transmission BSDF (`difftrans` is absent),
`diffuse` is black on its back face, `twosided` refuses nested BSDFs with a transmission
component, `blendbsdf` mixes with a scalar weight (`eval_1`) so it cannot give per-channel R and T
(and `rgb` textures refuse the > 1 albedos a rescaled mix would need), and `principledthin` couples
transmission to a Disney diffuse lobe and a specular sheen, so its albedo is not R + T. The lobes here are those of PAPER-OPTICS.md: both close to Lambertian.
Python BSDFs are traced once per kernel in the JIT variants (no per-ray Python cost); in
`scalar_rgb` they run per ray, which is slow but correct.
"""
from __future__ import annotations

from typing import Sequence

import drjit as dr
import mitsuba as mi

from .errors import RenderError

PLUGIN = "tearsheet_paper"
# Reflectance + transmittance may exceed 1 by this much per channel (float rounding of scene values).
ALBEDO_SLACK = 1e-6


def paper_bsdf_class() -> type:
    """The PaperBSDF class for the active variant (mi.BSDF is a different class in each variant, so
    the subclass is made after `mi.set_variant`)."""

    class PaperBSDF(mi.BSDF):
        """Two-sided diffuse reflection + diffuse transmission; properties `reflectance` and
        `transmittance` (ScalarColor3f, linear RGB)."""

        def __init__(self, props: mi.Properties) -> None:
            mi.BSDF.__init__(self, props)
            r, t = props["reflectance"], props["transmittance"]
            # Either constant RGB triples or textures (per-vertex attributes of the torn fringe).
            self.textured = isinstance(r, mi.Texture)
            if self.textured:
                self.reflectance_tex, self.transmittance_tex = r, t
                self.reflectance_rgb = self.transmittance_rgb = "texture"
                self.p_reflect = 0.5
            else:
                r = [float(c) for c in r]
                t = [float(c) for c in t]
                self.reflectance_rgb = tuple(r)
                self.transmittance_rgb = tuple(t)
                self.reflectance = mi.Color3f(*r)
                self.transmittance = mi.Color3f(*t)
                total = sum(r) + sum(t)
                self.p_reflect = sum(r) / total if total > 0 else 1.0
            both = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
            self.m_components = [mi.BSDFFlags.DiffuseReflection | both, mi.BSDFFlags.DiffuseTransmission | both]
            self.m_flags = self.m_components[0] | self.m_components[1]

        def _rt(self, si, active):
            """(R, T, probability of sampling reflection when both lobes are on) at `si`."""
            if not self.textured:
                return self.reflectance, self.transmittance, self.p_reflect
            r = self.reflectance_tex.eval(si, active)
            t = self.transmittance_tex.eval(si, active)
            sr, st = r[0] + r[1] + r[2], t[0] + t[1] + t[2]
            return r, t, dr.select(sr + st > 0, sr / (sr + st), 1.0)

        def _lobes(self, ctx: mi.BSDFContext, p_both=None) -> tuple[bool, bool, float]:
            """(reflection enabled, transmission enabled, probability of sampling reflection)."""
            has_r = ctx.is_enabled(mi.BSDFFlags.DiffuseReflection, 0)
            has_t = ctx.is_enabled(mi.BSDFFlags.DiffuseTransmission, 1)
            if has_r and has_t:
                return True, True, self.p_reflect if p_both is None else p_both
            return has_r, has_t, 1.0 if has_r else 0.0

        def eval_diffuse_reflectance(self, si, active=True):
            return self._rt(si, active)[0]

        def sample(self, ctx, si, sample1, sample2, active=True):
            R, T, p_both = self._rt(si, active)
            has_r, has_t, p_r = self._lobes(ctx, p_both)
            cos_i = mi.Frame3f.cos_theta(si.wi)
            reflect = sample1 < p_r
            local = mi.warp.square_to_cosine_hemisphere(sample2)
            side = dr.select(reflect, dr.sign(cos_i), -dr.sign(cos_i))
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = mi.Vector3f(local.x, local.y, local.z * side)
            bs.eta = 1.0
            p_lobe = dr.select(reflect, p_r, 1.0 - p_r)
            bs.pdf = p_lobe * dr.abs(local.z) * dr.inv_pi
            bs.sampled_component = dr.select(reflect, mi.UInt32(0), mi.UInt32(1))
            bs.sampled_type = dr.select(reflect, mi.UInt32(+mi.BSDFFlags.DiffuseReflection),
                                        mi.UInt32(+mi.BSDFFlags.DiffuseTransmission))
            zero = mi.Color3f(0.0)
            w_r = R / dr.maximum(p_r, 1e-6) if has_r else zero
            w_t = T / dr.maximum(1.0 - p_r, 1e-6) if has_t else zero
            ok = active & (cos_i != 0) & (p_lobe > 0) & (local.z > 0)
            return bs, dr.select(ok, dr.select(reflect, w_r, w_t), zero)

        def eval(self, ctx, si, wo, active=True):
            R, T, _ = self._rt(si, active)
            has_r, has_t, _ = self._lobes(ctx)
            cos_i, cos_o = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
            f_r = R if has_r else mi.Color3f(0.0)
            f_t = T if has_t else mi.Color3f(0.0)
            value = dr.select(cos_i * cos_o > 0, f_r, f_t) * (dr.abs(cos_o) * dr.inv_pi)
            return dr.select(active & (cos_i * cos_o != 0), value, mi.Color3f(0.0))

        def pdf(self, ctx, si, wo, active=True):
            _, _, p_both = self._rt(si, active)
            _, _, p_r = self._lobes(ctx, p_both)
            cos_i, cos_o = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
            p_lobe = dr.select(cos_i * cos_o > 0, p_r, 1.0 - p_r)
            return dr.select(active & (cos_i * cos_o != 0), p_lobe * dr.abs(cos_o) * dr.inv_pi, 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def traverse(self, callback) -> None:
            pass  # nothing is differentiable or editable: a changed material is a new scene

        def to_string(self) -> str:
            return f"PaperBSDF[reflectance={self.reflectance_rgb}, transmittance={self.transmittance_rgb}]"

    return PaperBSDF


def register() -> None:
    """Register the plugin with the active Mitsuba variant (call after `mi.set_variant`)."""
    cls = paper_bsdf_class()
    mi.register_bsdf(PLUGIN, lambda props: cls(props))


def paper_bsdf(reflectance: Sequence[float], transmittance: Sequence[float]) -> dict:
    """The paper BSDF as a Mitsuba scene-dict entry; `reflectance`, `transmittance`: 3 floats in
    [0, 1] (linear RGB) with R + T ≤ 1 per channel (else RenderError)."""
    r, t = tuple(map(float, reflectance)), tuple(map(float, transmittance))
    if len(r) != 3 or len(t) != 3:
        raise RenderError(f"paper BSDF: reflectance {r} and transmittance {t} must be RGB triples")
    for c in range(3):
        if not (0.0 <= r[c] <= 1.0 and 0.0 <= t[c] <= 1.0) or r[c] + t[c] > 1.0 + ALBEDO_SLACK:
            raise RenderError(f"paper BSDF: channel {c}: reflectance {r[c]:g} + transmittance {t[c]:g} "
                              "must each lie in [0, 1] and sum to at most 1")
    return {"type": PLUGIN, "reflectance": mi.ScalarColor3f(*r), "transmittance": mi.ScalarColor3f(*t)}


def vertex_paper_bsdf() -> dict:
    """The paper BSDF reading R and T per vertex (mesh attributes `vertex_reflectance`,
    `vertex_transmittance`, each RGB): the torn fringe, whose optics vary with its split depth."""
    return {"type": PLUGIN,
            "reflectance": {"type": "mesh_attribute", "name": "vertex_reflectance"},
            "transmittance": {"type": "mesh_attribute", "name": "vertex_transmittance"}}
