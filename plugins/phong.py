"""Modified Phong BSDF (``type="phong"``): a Lambertian base plus a normalized glossy lobe.

This is the energy-conserving ("modified") Phong model of Lafortune & Willems (1994), the
material model of the Lightcuts paper (Walter et al. 2005). Mitsuba 3 ships no Phong BSDF; this
plugin works with Mitsuba's own integrators (``path``, ``direct``, ...) and with ours.

With :math:`\\mathbf{r} = (-\\omega_i^x, -\\omega_i^y, \\omega_i^z)` the mirror reflection of the
incident direction about the shading normal and :math:`\\cos\\alpha = \\max(0,
\\mathbf{r}\\cdot\\omega_o)`:

.. math::

    f(\\omega_i, \\omega_o) = \\frac{k_d}{\\pi} + k_s \\frac{n + 2}{2\\pi} \\cos^n\\alpha

``eval`` returns :math:`f \\cos\\theta_o` (Mitsuba's convention). The BSDF is one-sided like
``diffuse``: it is zero when :math:`\\omega_i` or :math:`\\omega_o` lies below the surface (wrap
it in a ``twosided`` BSDF for two-sided use). It is reciprocal, and its hemispherical albedo
never exceeds :math:`k_d + k_s` (it equals it at normal incidence; at grazing incidence part of
the glossy lobe falls below the horizon and is lost).

.. pluginparameters::

 * - diffuse_reflectance
   - |spectrum| or |texture|
   - Diffuse reflectance :math:`k_d` (default: 0.5). A float, an ``<rgb>`` or any texture
     (e.g. ``bitmap``).
   - |exposed|, |differentiable|
 * - specular_reflectance
   - |spectrum| or |texture|
   - Specular (glossy) reflectance :math:`k_s` (default: 0.2).
   - |exposed|, |differentiable|
 * - exponent
   - |float|
   - Phong exponent :math:`n`, a finite number in :math:`(0, 10^5]`; larger is shinier
     (default: 30).
   - |exposed|

Energy conservation requires :math:`k_d + k_s \\le 1`. When both reflectances are constant
(spatially uniform) this is checked at load (and after ``params.update()``) in every channel,
and a violation raises ``ValueError`` naming ``diffuse_reflectance`` and
``specular_reflectance``; in spectral variants it is checked at every visible wavelength
(5 nm steps; note that sRGB upsampling can make a spectrum exceed its RGB values). When either is a spatially varying texture the check is skipped
(the user is responsible). An unknown parameter name is an error. Only unpolarized behaviour
is modelled (polarized variants get a depolarizer).

Sampling picks the diffuse or the glossy lobe with probability proportional to the mean (over
channels) of :math:`k_d` and :math:`k_s` at the hit point, then samples a cosine-weighted
hemisphere or a :math:`\\cos^n` lobe around :math:`\\mathbf{r}`; the returned pdf is that of the
mixture. Components: 0 = diffuse (``DiffuseReflection``), 1 = glossy (``GlossyReflection``).

Attributes for integrators: ``eval_attribute`` / ``eval_attribute_1`` / ``eval_attribute_3`` and
``has_attribute`` know ``"diffuse_reflectance"``, ``"specular_reflectance"`` and ``"exponent"``
(any other name gives zeros, as Mitsuba's built-in BSDFs do in JIT variants);
``eval_diffuse_reflectance(si)`` returns :math:`k_d`. The Python attributes ``kd`` and ``ks``
(textures) and ``exponent`` (a Python float) are also available.

.. tabs::

    .. code-tab:: xml

        <bsdf type="phong">
            <rgb name="diffuse_reflectance" value="0.4, 0.3, 0.2"/>
            <float name="specular_reflectance" value="0.3"/>
            <float name="exponent" value="50"/>
        </bsdf>

    .. code-tab:: python

        {'type': 'phong',
         'diffuse_reflectance': {'type': 'rgb', 'value': [0.4, 0.3, 0.2]},
         'specular_reflectance': 0.3,
         'exponent': 50}

Register with :func:`register` (``import lightcuts`` does it).
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.params import Params

PLUGIN = "phong"
EXPONENT_MAX = 1e5
_ATTRIBUTES = ("diffuse_reflectance", "specular_reflectance", "exponent")


def _check_exponent(value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or not 0.0 < value <= EXPONENT_MAX:
        raise ValueError(f"{PLUGIN}: parameter 'exponent' = {value!r} is invalid; "
                         f"allowed: a finite number in (0, {EXPONENT_MAX:g}]")
    return float(value)


def _constant_values(*textures):
    """(labels, values) of spatially uniform textures: one entry per channel (RGB/mono) or per
    visible wavelength in 5 nm steps (spectral); ``None`` if any texture varies spatially."""
    if any(t.is_spatially_varying() for t in textures):
        return None
    if mi.is_spectral:
        lam = np.arange(mi.MI_CIE_MIN, mi.MI_CIE_MAX + 1, 5, dtype=np.float32)
        si = dr.zeros(mi.SurfaceInteraction3f, len(lam))
        si.wavelengths = mi.UnpolarizedSpectrum(mi.Float(lam))
        labels = [f"{x:g} nm" for x in lam]
        take = lambda a: a[0]  # noqa: E731  (all 4 wavelengths of a lane are equal)
    else:
        si = dr.zeros(mi.SurfaceInteraction3f, 1)
        labels = ["R", "G", "B"] if mi.is_rgb else ["Y"]
        take = lambda a: a.ravel()  # noqa: E731
    zero = dr.zeros(mi.UnpolarizedSpectrum, dr.width(si))
    values = [take(np.array(t.eval(si) + zero, dtype=np.float64)) for t in textures]
    return labels, values


class PhongBSDF(mi.BSDF):
    """Modified (energy-conserving) Phong BSDF; see the module docstring."""

    def __init__(self, props):
        mi.BSDF.__init__(self, props)
        p = Params(props, PLUGIN)
        p.known.update(("diffuse_reflectance", "specular_reflectance"))
        self.kd = props.get_texture("diffuse_reflectance", 0.5)
        self.ks = props.get_texture("specular_reflectance", 0.2)
        p.known.add("exponent")
        if "exponent" in props:
            self.exponent = _check_exponent(props.get("exponent"))
        else:
            self.exponent = 30.0
        p.check_unknown()
        self._n = dr.opaque(mi.Float, self.exponent)
        self._check_energy()

        diffuse = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        glossy = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
        self.m_components = [diffuse, glossy]
        self.m_flags = diffuse | glossy

    # ------------------------------------------------------------------ validation
    def _check_energy(self) -> None:
        res = _constant_values(self.kd, self.ks)
        if res is None:
            return  # textured: not checked (documented)
        labels, (kd, ks) = res
        total = kd + ks
        worst = int(np.argmax(total))
        if total[worst] > 1.0 + 1e-6:
            raise ValueError(
                f"{PLUGIN}: parameters 'diffuse_reflectance' + 'specular_reflectance' = "
                f"{kd[worst]:.6g} + {ks[worst]:.6g} = {total[worst]:.6g} > 1 (channel "
                f"{labels[worst]}); the BSDF would create energy. Lower them so that their sum "
                f"is <= 1 in every channel")

    # ------------------------------------------------------------------ helpers
    def _lobes(self, ctx):
        return (ctx.is_enabled(mi.BSDFFlags.DiffuseReflection, 0),
                ctx.is_enabled(mi.BSDFFlags.GlossyReflection, 1))

    def _glossy_probability(self, ctx, si, active, kd=None, ks=None):
        """Probability of sampling the glossy lobe: ratio of the mean (over channels) albedos."""
        has_diffuse, has_glossy = self._lobes(ctx)
        if not has_glossy:
            return mi.Float(0.0)
        if not has_diffuse:
            return mi.Float(1.0)
        md = dr.mean(self.kd.eval(si, active) if kd is None else kd)
        ms = dr.mean(self.ks.eval(si, active) if ks is None else ks)
        total = md + ms
        return dr.select(total > 0, ms / dr.maximum(total, 1e-20), 0.0)

    def _eval_pdf(self, ctx, si, wo, active):
        """(f·cosθo, pdf) of direction ``wo`` (local frame)."""
        has_diffuse, has_glossy = self._lobes(ctx)
        cos_i = mi.Frame3f.cos_theta(si.wi)
        cos_o = mi.Frame3f.cos_theta(wo)
        active = active & (cos_i > 0) & (cos_o > 0)
        n = self._n
        cos_a = dr.maximum(dr.dot(mi.reflect(si.wi), wo), 0.0)
        lobe = dr.power(cos_a, n)  # cos^n α, 0 at cos α = 0
        kd = self.kd.eval(si, active) if has_diffuse else None
        ks = self.ks.eval(si, active) if has_glossy else None
        value = dr.zeros(mi.UnpolarizedSpectrum)
        if has_diffuse:
            value += kd * dr.inv_pi
        if has_glossy:
            value += ks * ((n + 2.0) * dr.inv_two_pi * lobe)
        ps = self._glossy_probability(ctx, si, active, kd, ks)
        pdf = (1.0 - ps) * cos_o * dr.inv_pi + ps * (n + 1.0) * dr.inv_two_pi * lobe
        value = dr.select(active, value * cos_o, 0.0)
        pdf = dr.select(active, pdf, 0.0)
        if mi.is_polarized:
            value = mi.depolarizer(value)
        return value, pdf

    # ------------------------------------------------------------------ BSDF interface
    def sample(self, ctx, si, sample1, sample2, active=True):
        has_diffuse, has_glossy = self._lobes(ctx)
        bs = dr.zeros(mi.BSDFSample3f)
        active = mi.Bool(active) & (mi.Frame3f.cos_theta(si.wi) > 0)
        if not (has_diffuse or has_glossy):
            return bs, dr.zeros(mi.Spectrum)

        ps = self._glossy_probability(ctx, si, active)
        glossy = sample1 < ps

        wo_d = mi.warp.square_to_cosine_hemisphere(sample2)
        n = self._n
        cos_a = dr.power(sample2.x, dr.rcp(n + 1.0))
        sin_a = dr.safe_sqrt(1.0 - cos_a * cos_a)
        sin_p, cos_p = dr.sincos(dr.two_pi * sample2.y)
        lobe_local = mi.Vector3f(sin_a * cos_p, sin_a * sin_p, cos_a)
        wo_g = mi.Frame3f(mi.reflect(si.wi)).to_world(lobe_local)
        wo = dr.select(glossy, wo_g, wo_d)

        value, pdf = self._eval_pdf(ctx, si, wo, active)
        active &= (pdf > 0) & (mi.Frame3f.cos_theta(wo) > 0)

        bs.wo = wo
        bs.pdf = dr.select(active, pdf, 0.0)
        bs.eta = 1.0
        bs.sampled_type = dr.select(glossy, mi.UInt32(+mi.BSDFFlags.GlossyReflection),
                                    mi.UInt32(+mi.BSDFFlags.DiffuseReflection))
        bs.sampled_component = dr.select(glossy, mi.UInt32(1), mi.UInt32(0))
        weight = dr.select(active, value / dr.maximum(pdf, 1e-20), 0.0)
        return bs, weight

    def eval(self, ctx, si, wo, active=True):
        return self._eval_pdf(ctx, si, wo, mi.Bool(active))[0]

    def pdf(self, ctx, si, wo, active=True):
        return self._eval_pdf(ctx, si, wo, mi.Bool(active))[1]

    def eval_pdf(self, ctx, si, wo, active=True):
        return self._eval_pdf(ctx, si, wo, mi.Bool(active))

    def eval_diffuse_reflectance(self, si, active=True):
        return self.kd.eval(si, active)

    # ------------------------------------------------------------------ attributes
    def has_attribute(self, name, active=True):
        return mi.Bool(name in _ATTRIBUTES)

    def eval_attribute(self, name, si, active=True):
        if name == "diffuse_reflectance":
            return self.kd.eval(si, active)
        if name == "specular_reflectance":
            return self.ks.eval(si, active)
        if name == "exponent":
            return mi.UnpolarizedSpectrum(self._n)
        return dr.zeros(mi.UnpolarizedSpectrum)

    def eval_attribute_1(self, name, si, active=True):
        if name == "diffuse_reflectance":
            return self.kd.eval_1(si, active)
        if name == "specular_reflectance":
            return self.ks.eval_1(si, active)
        if name == "exponent":
            return mi.Float(self._n)
        return mi.Float(0.0)

    def eval_attribute_3(self, name, si, active=True):
        if name == "diffuse_reflectance":
            return self.kd.eval_3(si, active)
        if name == "specular_reflectance":
            return self.ks.eval_3(si, active)
        if name == "exponent":
            return mi.Color3f(self._n)
        return dr.zeros(mi.Color3f)

    # ------------------------------------------------------------------ parameters
    def traverse(self, callback):
        callback.put("diffuse_reflectance", self.kd, mi.ParamFlags.Differentiable)
        callback.put("specular_reflectance", self.ks, mi.ParamFlags.Differentiable)
        callback.put("exponent", self._n, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys=[]):
        # mi.SceneParameters writes into self._n in place, so the array object must be kept.
        if "exponent" in keys or not keys:
            n = self._n
            try:
                if dr.width(n) != 1:
                    raise ValueError(f"{PLUGIN}: parameter 'exponent' must be a single number "
                                     f"(got {dr.width(n)} values)")
                value = _check_exponent(float(n[0]))
            except ValueError:
                mi.set_property(n, mi.Float(self.exponent))  # keep the BSDF valid
                dr.make_opaque(n)
                raise
            self.exponent = value
            dr.make_opaque(n)
        self._check_energy()

    def class_name(self):
        # Python subclasses otherwise report the base name "BSDF" (seen from Python only).
        return "PhongBSDF"

    def to_string(self):
        return (f"PhongBSDF[\n"
                f"  diffuse_reflectance = {_indent(self.kd)},\n"
                f"  specular_reflectance = {_indent(self.ks)},\n"
                f"  exponent = {self.exponent:g}\n"
                f"]")


def _indent(obj) -> str:
    return str(obj).replace("\n", "\n  ")


def create(props):
    return PhongBSDF(props)
