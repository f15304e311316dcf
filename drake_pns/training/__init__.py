"""Training stages (thin entry points over envs/ and learning/)."""


class PipelineError(RuntimeError):
    """A stage that cannot produce its result from what the earlier stages left (a clear message).
    Defined here, not in pipeline.py, so the command line can catch it without importing the stages at start-up."""
