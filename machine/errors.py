"""Bad input to the machine layer: a database record, variant, scenario or geometry that
cannot be used. The command line turns it into exit status 2."""


class MachineInputError(ValueError):
    pass
