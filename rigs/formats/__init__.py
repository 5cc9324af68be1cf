"""Raw formats a rig writes (TDMS, CSV with a TOML sidecar, LVM), units, and channel maps."""
