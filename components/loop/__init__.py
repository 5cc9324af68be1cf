"""The component-level loop: candidate effects, the residual's signature, the augmented
problem, the scores of a candidate, its joint fit, the selection rounds and the search."""
