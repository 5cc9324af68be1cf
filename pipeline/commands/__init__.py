"""The click commands of `washlab`, one module per command: they parse options and call a stage."""
