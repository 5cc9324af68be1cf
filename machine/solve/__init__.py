"""Spin scenarios and simulations of the assembled machine."""
