"""Tools on top of the engine: the ``lightcuts`` command line and the comparison against Mitsuba's ``path``."""
