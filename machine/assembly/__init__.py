"""A machine description assembled into an Exudyn system, and its static equilibrium."""
