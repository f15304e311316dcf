"""torch-only learning code; never imports pydrake.

- ``networks``: the privileged task policy (stacked observations + properties + goal) and the
  recurrent exploration policy, each with its critic.
- ``estimator``: the property and uncertainty estimator (LSTM or Transformer members), the
  ensemble with its Gaussian NLL loss and mixture moments, and the exploration reward.
- ``checkpoints``: atomic save and checked load of module weights with their task, property
  names and resolved config.
"""
