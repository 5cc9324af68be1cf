"""The machine's force elements from its component choices, and how the solver treats them."""
