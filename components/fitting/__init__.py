"""Identification of component models from averaged cycles: rig forward models, the least-squares problem of Eq. 18-19, its starts and polish."""
