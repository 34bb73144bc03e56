"""crowd: the crowd-animation framework built on the lightcuts engine (thesis ch. 2).

Animated crowds of agents in a static Mitsuba scene, rendered frame by frame with global
illumination: direct light and indirect light (VPLs on static and on moving geometry, two light
trees) with Lightcuts, a per-pixel perceptual threshold map from feeler rays, temporally stable
VPLs, and morphological antialiasing. The engine (``lightcuts``) never imports this package.

Importing it imports ``lightcuts`` first, which finds a usable libLLVM and selects the Mitsuba
variant before any crowd module imports mitsuba.
"""
import lightcuts  # noqa: F401
