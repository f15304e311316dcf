"""Drake code never imports torch; shared definitions import neither torch nor pydrake."""

import subprocess
import sys

import pytest

DRAKE_ONLY = [
    "drake_pns.scene.training",
    "drake_pns.scene.hifi",
    "drake_pns.scene.sim",
    "drake_pns.scene.apply",
    "drake_pns.scene.checks",
    "drake_pns.scene.iiwa",
    "drake_pns.scene.cartpole",
    "drake_pns.scene.iiwa_scene",
    "drake_pns.scene.iiwa_limits",
    "drake_pns.scene.arm_calibration",
    "drake_pns.scene.restitution",
    "drake_pns.scene.restitution_calibration",
    "drake_pns.scene.models",
    "drake_pns.scene.visualization",
    "drake_pns.envs.drake_env",
    "drake_pns.envs.cartpole",
    "drake_pns.envs.cartpole_lqr",
    "drake_pns.envs.worker",
]
PLAIN = [
    "drake_pns.properties",
    "drake_pns.layout",
    "drake_pns.config",
    "drake_pns.envs.task_rules",
    "drake_pns.envs.observation",
    "drake_pns.sensitivity",
    "drake_pns.uncertainty",
    "drake_pns.switching",
    "drake_pns.io",
    "drake_pns.training",
    "drake_pns.envs.scripted",
    "drake_pns.envs.expert",
    "drake_pns.scene.arm_response",
    "drake_pns.envs.base",
    "drake_pns.scene.frames",
    "drake_pns.tasks",
    "drake_pns.plotting",
    "drake_pns.parallel",
]
MEETING = ["drake_pns.envs.vec_env"]
"""Where Drake and torch meet, besides the rooms above them (bundle, evaluation, deploy,
training): the vectorised runner turns the workers' numpy batches into torch tensors."""


TORCH_ONLY = [
    "drake_pns.learning",
    "drake_pns.learning.networks",
    "drake_pns.learning.estimator",
    "drake_pns.learning.checkpoints",
    "drake_pns.learning.ppo",
    "drake_pns.learning.rollout",
    "drake_pns.learning.estimator_training",
    "drake_pns.learning.imitation",
]


def _loaded(module):
    code = f"import sys, {module}; print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'pydrake'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("module", DRAKE_ONLY)
def test_drake_modules_do_not_import_torch(module):
    assert not any(m.startswith("torch") for m in _loaded(module))


@pytest.mark.parametrize("module", PLAIN)
def test_shared_definitions_import_neither(module):
    assert _loaded(module) == set()


@pytest.mark.parametrize("module", TORCH_ONLY)
def test_learning_modules_do_not_import_pydrake(module):
    loaded = _loaded(module)
    assert "torch" in loaded or module == "drake_pns.learning"
    assert not any(m.startswith("pydrake") for m in loaded)


def test_every_module_of_the_shared_drake_and_torch_rooms_is_classified():
    """A new module in scene/, envs/, learning/ or the base layer must join one of the lists."""
    from pathlib import Path

    from test_layers import LAYERS  # tests/ is on sys.path (pytest's rootdir)

    root = Path(__file__).resolve().parents[1] / "drake_pns"
    base = dict(LAYERS)["base"]
    modules = {f"drake_pns.{m}" for m in base}
    for room in ("scene", "envs", "learning"):
        for path in (root / room).glob("*.py"):
            if path.stem != "__init__":
                modules.add(f"drake_pns.{room}.{path.stem}")
    classified = set(DRAKE_ONLY) | set(PLAIN) | set(TORCH_ONLY) | set(MEETING)
    assert not modules - classified, f"unclassified: {sorted(modules - classified)}"
