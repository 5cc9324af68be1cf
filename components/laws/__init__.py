"""Force laws of the functional components (springs, dampers, feet, bushings), each equation once."""
