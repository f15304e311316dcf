"""drake_pns: Poke and Strike (Aoyama et al., CoRL 2025) on Drake.

The package is split into rooms that do not import each other's heavy dependencies:

- ``drake_pns.properties``, ``drake_pns.layout``, ``drake_pns.config``: plain Python/numpy
  definitions shared by everything (property sets, task geometry, typed configs).
- ``drake_pns.scene``: Drake models, scene builders, property application, physics checks.
  Never imports torch.
- ``drake_pns.envs``: training environments. The per-environment simulation is Drake and numpy
  only (it runs in worker processes without torch); ``drake_pns.envs.vec_env`` is the one module
  that hands batches to torch.
"""

__version__ = "0.1.0"
