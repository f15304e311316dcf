"""Training environments: one small Drake diagram per environment (``drake_env``, ``cartpole``),
batched over worker processes by ``vec_env`` (the only module here that imports torch)."""
