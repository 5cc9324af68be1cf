"""Processing of sampled rig signals: tachometer, glitches, steady state, period averaging, cycles."""
