"""Bad input to the pipeline layer (a pipeline file, a missing stage output): exit 2."""


class PipelineInputError(ValueError):
    pass
