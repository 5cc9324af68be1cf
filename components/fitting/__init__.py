"""Identification of component models from averaged cycles: rig forward models, starts, Eq. 18-20."""
