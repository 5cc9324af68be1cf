"""The machine description: bodies, points, assumptions, component choices and effect records (no Exudyn)."""
