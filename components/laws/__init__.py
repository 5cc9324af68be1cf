"""Force laws of the functional components, each equation once: springs, friction and
hysteresis (the strut dampers), feet, bushings, written over `ops` (numpy by default)."""
