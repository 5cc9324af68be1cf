"""The virtual machine rig: a truth machine's spin run written as raw machine-rig files."""
