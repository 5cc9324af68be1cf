"""Building blocks of the Exudyn machine: rigid bodies, joints, the spinning parts' loads."""
