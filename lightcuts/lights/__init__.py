"""The light set: point lights of every kind from a scene's emitters, VPLs, and how one light is evaluated at a shading point."""
