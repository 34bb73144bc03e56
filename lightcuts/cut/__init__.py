"""The cut through the light tree: the per-lane heap, Lightcuts refinement, the stochastic cut and reconstruction cuts."""
