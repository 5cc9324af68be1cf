"""Bad input to the component layer: an unknown model, a parameter out of bounds, cycles
that cannot be fitted. The command line turns it into exit status 2."""


class ModelInputError(ValueError):
    pass
