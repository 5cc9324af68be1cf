"""The component-level loop: candidate effects, the residual's signature, the search."""
