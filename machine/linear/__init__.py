"""Linearisation at the static equilibrium: natural frequencies, modes, Campbell data."""
