"""The machine-level loop: candidate effects, residual, search, and the augmented variant."""
