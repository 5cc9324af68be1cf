"""Figures the stages write (matplotlib, written atomically)."""
