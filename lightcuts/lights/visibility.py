"""Shadow-ray visibility V of the light-set integrators, through pass-through surfaces.

A ``null`` or ``mask`` BSDF lets light through where its opacity is below 1: a shadow ray
that meets one goes on, weighted by the surface's un-scattered transmission (Mitsuba's
``eval_null_transmission``: 1 − opacity for a mask, 1 for ``null``), and V is the product of
those weights over the crossings (an opaque surface: 0) — the fractional visibility of a
cut-out leaf. At most ``max_crossings`` surfaces are stepped through (the integrator's
``max_depth``: Mitsuba's ``path`` reaches that light only through as many BSDF-sampled
pass-throughs); a ray with more is taken as occluded. A scene without such BSDFs keeps the
single ``ray_test`` per ray and a boolean V: its kernels hold nothing of this.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lightcuts.scene import null_bsdfs

#: crossings followed where no integrator says (its ``max_depth`` default)
MAX_CROSSINGS = 8


class ShadowRays:
    """V along shadow rays in one scene (module doc): :meth:`__call__` gives a Bool where
    the scene has no pass-through surface, else a Color3f transmittance; :meth:`apply`
    weights a contribution by either."""

    def __init__(self, scene, max_crossings: int):
        self.scene, self.max_crossings = scene, max_crossings
        #: whether V can be fractional (the scene has null / mask BSDFs)
        self.fractional = null_bsdfs(scene)

    def __call__(self, ray: mi.Ray3f, active):
        """V of each active lane's ray (0 / False elsewhere)."""
        if not self.fractional:
            return active & ~self.scene.ray_test(ray, active)
        return self.transmittance(ray, active)

    @staticmethod
    def apply(value, v):
        """``value`` seen with visibility ``v`` (as :meth:`__call__` returns it)."""
        if isinstance(v, mi.Bool):
            return dr.select(v, value, 0.0)
        return value * v

    def transmittance(self, ray: mi.Ray3f, active) -> mi.Color3f:
        """Π (1 − opacity) over the pass-through surfaces the ray crosses before ``maxt``; 0
        where it meets an opaque surface or more than ``max_crossings`` pass-through ones."""
        scene, n = self.scene, dr.width(active)
        ray = mi.Ray3f(ray)
        t = dr.select(active, mi.Color3f(1.0), mi.Color3f(0.0))
        # Most rays meet nothing: one ray_test settles them, the loop walks the others.
        go = active & scene.ray_test(ray, active)

        def cond(ray, t, go, depth):
            return go

        def body(ray, t, go, depth):
            si = scene.ray_intersect(ray, go)
            hit = go & si.is_valid()
            bsdf = si.bsdf()
            passes = hit & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Null) & \
                (depth < self.max_crossings)
            t[hit] = t * dr.select(passes, bsdf.eval_null_transmission(si, passes), 0.0)
            go = passes & dr.any(t > 0)
            # The rest of the segment, from just past the surface (the same ``d``: ``maxt``
            # keeps its units).
            nxt = si.spawn_ray(ray.d)
            ray[go] = mi.Ray3f(nxt.o, ray.d, ray.maxt - si.t, ray.time, ray.wavelengths)
            return ray, t, go, depth + 1

        _, t, _, _ = dr.while_loop((ray, t, go, dr.zeros(mi.UInt32, n)), cond, body,
                                   label="shadow_transmittance")
        return t
