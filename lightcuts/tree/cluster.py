"""What the bounds of a light cluster need at a shading point, shared by every consumer of
the trees: Lightcuts' error bound (:mod:`lightcuts.cut.refine`) and the stochastic cut's
importance (:mod:`lightcuts.cut.stochastic`) are both M^bound · G^bound · I of this geometry,
so they cannot drift apart (Walter et al. 2005 §4.1; thesis 4.1.3.1; Yuksel 2019 §3).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lightcuts.lights.evaluate import Attenuation
from lightcuts.tree.forest import LightForest, NodeRecord
from lightcuts.tree.geometric_bound import geometric_bound


class ClusterGeometry:
    """A node's cluster seen from each lane's point ``x``: its box, kind, cone and intensity,
    G^bound (per kind, selected per lane) and the box of light directions ``[dmin, dmax]`` the
    material bound takes. Read from ``record`` (the node's :class:`NodeRecord`, or its
    :class:`lightcuts.tree.forest.ChildRecord` in its parent's pair record), or one gather of
    the node's record where ``m``. ``cone`` (axis or its ``Frame3f``, cos), where given, is
    the one cone every node of the forest has: a constant in the kernel instead of the
    record's fields (the same bound in fewer instructions; see
    :func:`lightcuts.cut.stochastic.shared_orientation`)."""

    def __init__(self, f: LightForest, x, node, m, atten: Attenuation, intensity=None,
                 record=None, cone=None):
        r = NodeRecord(f, node, m) if record is None else record
        self.bmin, self.bmax = r.bmin, r.bmax
        self.kind = f.kind_of(node) if len(f.kinds) > 1 else None
        axis = self.cone = None
        if any(k.has_axis for k in f.kinds):
            axis, self.cone = (r.axis, r.cone_cos) if cone is None else cone
        beam = cutoff = None
        if f.has_spot:
            # A child's record (forest.ChildRecord) carries its spot angles; a node's does not.
            spot = getattr(r, "spot", None)
            beam, cutoff = spot if spot is not None else \
                dr.gather(mi.Array2f, f.spot_angles, node, m)
        self.g = self.dmin = self.dmax = None
        for k in f.kinds:
            gk, (lo, hi) = geometric_bound(k, x, self.bmin, self.bmax, axis, self.cone, beam,
                                           cutoff, atten)
            if self.g is None:
                self.g, self.dmin, self.dmax = gk, lo, hi
            else:
                s = self.kind == int(k)
                self.g = dr.select(s, gk, self.g)
                self.dmin, self.dmax = dr.select(s, lo, self.dmin), dr.select(s, hi, self.dmax)
        self.intensity = r.intensity if intensity is None else intensity
