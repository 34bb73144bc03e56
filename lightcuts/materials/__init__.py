"""Material bounds: per-BSDF upper bounds of ``bsdf.eval`` over a box of light directions, the M of Lightcuts' error bound."""
