"""The trained pieces a one-shot episode needs, loaded together and checked against each other.

A checkpoint folder (``models/checkpoints/<task>/`` for the shipped ones, or a pipeline run's
``deploy/`` folder) holds::

    bundle.json                  manifest: task, property names, time cap [s], file names,
                                 estimator_id (hash of the estimator's weights)
    task_policy.pt               kind "task_policy"        (drake_pns.learning.checkpoints)
    exploration_policy.pt        kind "exploration_policy"
    estimator.pt                 kind "estimator"
    uncertainty_thresholds.json  per-property switch thresholds [normalised std], for estimator_id
    sensitivity.json             the task-informed error thresholds and fits (stage 2)

``load_bundle`` raises ``BundleError`` (a ``CheckpointError``) naming the file and the mismatch
for a missing file, another task, another property set or thresholds computed for another
estimator, and the problem for a switch rule that cannot work: uncertainty thresholds that
gate no property (all +inf/null: only the time cap would ever switch) or a time cap shorter
than one control step. ``untrained_bundle`` builds randomly initialised networks with the same interfaces,
for tests and for building diagrams before training.

The networks of a task are built here (``make_task_policy``, ``make_exploration_policy``,
``make_estimator``: the task's observation and property dimensions and normalisation constants)
and loaded from their checkpoints (``load_task_policy``, ``load_exploration_policy``,
``load_estimator``), for the training stages and for everything that runs a trained bundle.
"""

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from drake_pns.config import PhysicsConfig
from drake_pns.envs.observation import ESTIMATOR_OBS_SCALE, OBS_DIM, OBS_SCALE, estimator_obs_mean
from drake_pns.io import read_schema_json, write_json_atomic
from drake_pns.learning.checkpoints import CheckpointError, load_checkpoint
from drake_pns.learning.estimator import EstimatorEnsemble
from drake_pns.learning.networks import ExplorationPolicyNet, RecurrentTaskPolicyNet, TaskPolicyNet
from drake_pns.properties import property_set
from drake_pns.sensitivity import load_sensitivity
from drake_pns.tasks import CARTPOLE, EXPLORATION_TIME_CAP_S, get_task
from drake_pns.uncertainty import load_thresholds

SCHEMA = "drake_pns.bundle"
SCHEMA_VERSION = 1
FILES = {
    "task_policy": "task_policy.pt",
    "exploration_policy": "exploration_policy.pt",
    "estimator": "estimator.pt",
    "uncertainty_thresholds": "uncertainty_thresholds.json",
    "sensitivity": "sensitivity.json",
}
DEFAULT_TIME_CAP_S = EXPLORATION_TIME_CAP_S
"""Exploration time cap [s] (60 control steps at 24 Hz): exploration episodes are trained this
long, and the switch happens at the latest here (our choice; the paper reports a mean
exploration under 1.2 s)."""


class BundleError(CheckpointError):
    """A checkpoint folder that is incomplete or whose parts do not belong together."""


@dataclass(frozen=True)
class PolicyBundle:
    """Everything the one-shot evaluation and the deployed diagram run on.

    uncertainty_thresholds (P,) compare with the ensemble's std in normalised units
    (``drake_pns.switching``); time_cap_s and min_exploration_time_s [s] (the switch rule's
    cap and floor; the floor is absent from bundles written before it existed, read as 0).
    error_thresholds (P,): the task-informed error thresholds of sensitivity.json [normalised
    units, absolute error], +inf for a saturated property (any error meets it); None when the
    bundle was not loaded from a folder."""

    task: str
    task_policy: TaskPolicyNet | RecurrentTaskPolicyNet
    exploration_policy: ExplorationPolicyNet
    estimator: EstimatorEnsemble
    uncertainty_thresholds: np.ndarray
    time_cap_s: float = DEFAULT_TIME_CAP_S
    estimator_id: str = "untrained"
    folder: str = ""
    min_exploration_time_s: float = 0.0
    error_thresholds: np.ndarray | None = None
    physics: PhysicsConfig = PhysicsConfig()
    """The training scene's physics the bundle was trained in (bundle.json's "physics"; a
    bundle written before it existed was trained in the planar 1/72 s scene, the default)."""

    @property
    def property_names(self):
        return property_set(self.task).names


def shipped_checkpoints(task):
    """The folder `pns demo` and `pns evaluate` read by default: models/checkpoints/<task>."""
    from drake_pns.scene.models import MODELS_DIR  # imports pydrake: only when asked

    return Path(MODELS_DIR) / "checkpoints" / task


def weights_id(module):
    """Short hash of a module's weights (names, shapes, values): identifies an estimator for
    its uncertainty thresholds, whatever file it was saved in (optimizer state excluded)."""
    h = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()[:16]


# -- the networks of a task: construction and checkpoint loading ------------------------------
CARTPOLE_OBS_SCALE = (1.0, 1.0, 0.5, 1.0)
"""Input scale of CartPoleEnv's observation [m, m/s, rad, rad/s]: the balancing regime's
rough size (track limit 3 m, pole limit pi/2 rad); the policy divides by it."""


def make_task_policy(task, init_std=1.0, *, stack=None, property_input="privileged", recurrent=False):
    """A freshly initialised TaskPolicyNet for `task` (draws from torch's global RNG): the
    manipulation tasks read the 5-vector observation (scaled by OBS_SCALE) and the goal
    (centred on the target, 0.05 m scale); CartPole reads its 4-vector state and no goal.
    `stack` and `property_input`: TaskPolicyNet's (the baselines' variants); recurrent: a
    RecurrentTaskPolicyNet on the same inputs instead (it reads no property and no stack)."""
    pset = property_set(task)
    variant = dict(stack=stack, property_input=property_input)
    if recurrent:
        if property_input != "none" or stack is not None:
            raise ValueError("a recurrent task policy reads no property and no stack (property_input 'none')")
        variant, net = {}, RecurrentTaskPolicyNet
    else:
        net = TaskPolicyNet
    if task == CARTPOLE:
        from drake_pns.envs.cartpole import CartPoleEnv  # its dims; imports pydrake, CartPole only

        return net(
            obs_dim=CartPoleEnv.obs_dim,
            num_props=pset.dim,
            action_dim=CartPoleEnv.action_dim,
            goal_dim=0,
            obs_std=torch.tensor(CARTPOLE_OBS_SCALE),
            init_std=init_std,
            **variant,
        )
    L = get_task(task).layout
    return net(
        obs_dim=OBS_DIM,
        num_props=pset.dim,
        obs_mean=torch.zeros(OBS_DIM),
        obs_std=torch.tensor(OBS_SCALE),
        goal_mean=torch.tensor(L.target_center),
        goal_std=torch.tensor([0.05, 0.05]),
        init_std=init_std,
        **variant,
    )


def make_exploration_policy(task, init_std=1.0):
    """A freshly initialised ExplorationPolicyNet (the observation scaled by OBS_SCALE)."""
    return ExplorationPolicyNet(
        obs_dim=OBS_DIM, obs_mean=torch.zeros(OBS_DIM), obs_std=torch.tensor(OBS_SCALE), init_std=init_std
    )


def make_estimator(task, kind="lstm", size=5, seed=0):
    """A freshly initialised EstimatorEnsemble of `size` `kind` members (seeded by `seed`)
    predicting `task`'s normalised properties from its observation."""
    pset = property_set(task)
    return EstimatorEnsemble.build(
        kind=kind,
        size=size,
        seed=seed,
        obs_dim=OBS_DIM,
        num_props=pset.dim,
        obs_mean=torch.tensor(estimator_obs_mean(task)),
        obs_std=torch.tensor(ESTIMATOR_OBS_SCALE),
    )


def load_task_policy(path, task):
    """A TaskPolicyNet (or, hparams "recurrent", a RecurrentTaskPolicyNet) from a checkpoint of
    the task-policy stage (checked on load), in eval mode."""
    pset = property_set(task)
    ckpt = load_checkpoint(path, "task_policy", task, pset.names)
    hp = dict(ckpt["config"]["policy"])
    if hp.pop("recurrent", False):
        policy = RecurrentTaskPolicyNet(**hp | {"hidden": tuple(hp["hidden"])})
    else:
        policy = TaskPolicyNet(**hp)
    _load_state(policy, ckpt["state_dict"]["policy"], path)
    return policy.eval()


def load_exploration_policy(path, task):
    """An ExplorationPolicyNet from a checkpoint of the exploration stage, in eval mode."""
    ckpt = load_checkpoint(path, "exploration_policy", task, property_set(task).names)
    hp = ckpt["config"]["policy"]
    policy = ExplorationPolicyNet(
        obs_dim=hp["obs_dim"],
        action_dim=hp["action_dim"],
        init_std=hp["init_std"],
        lstm_size=hp["lstm_size"],
        hidden=tuple(hp["hidden"]),
    )
    _load_state(policy, ckpt["state_dict"]["policy"], path)
    return policy.eval()


def load_estimator(path, task):
    """An EstimatorEnsemble from a checkpoint of the exploration stage, in eval mode."""
    pset = property_set(task)
    ckpt = load_checkpoint(path, "estimator", task, pset.names)
    kind, size, kwargs = _member_kwargs(ckpt["config"]["estimator"])
    est = EstimatorEnsemble.build(kind=kind, size=size, obs_dim=OBS_DIM, num_props=pset.dim, **kwargs)
    _load_state(est, ckpt["state_dict"]["estimator"], path)
    return est.eval()


def _member_kwargs(hparams):
    keep = {k: v for k, v in hparams.items() if k not in ("kind", "size", "obs_dim", "num_props")}
    return hparams["kind"], hparams["size"], keep


def _load_state(module, state_dict, path):
    try:
        module.load_state_dict(state_dict)
    except RuntimeError as err:  # shapes or keys of another network
        raise CheckpointError(f"checkpoint {path}: weights do not fit the network ({err})") from err


# -- the bundle ----------------------------------------------------------------------------------
def untrained_bundle(task, seed=0, thresholds=None, time_cap_s=DEFAULT_TIME_CAP_S, estimator_kind="lstm"):
    """Randomly initialised networks with the trained ones' shapes (for tests and diagrams).
    The torch RNG is forked, so the caller's stream is untouched."""
    pset = property_set(task)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        task_policy = make_task_policy(task).eval()
        exploration = make_exploration_policy(task).eval()
        estimator = make_estimator(task, kind=estimator_kind, seed=seed + 1).eval()
    th = np.full(pset.dim, 0.1) if thresholds is None else np.asarray(thresholds, dtype=float)
    return PolicyBundle(task, task_policy, exploration, estimator, th, float(time_cap_s))


def save_bundle_manifest(folder, task, time_cap_s, min_exploration_time_s=0.0, physics=PhysicsConfig()):
    """Write bundle.json for the files already in `folder` (estimator.pt must exist), with the
    training physics and the property ranges the networks were trained on."""
    folder = Path(folder)
    pset = property_set(task)
    write_json_atomic(
        folder / "bundle.json",
        {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "task": task,
            "property_names": list(property_set(task).names),
            "time_cap_s": float(time_cap_s),
            "min_exploration_time_s": float(min_exploration_time_s),
            "physics": physics.to_dict(),
            "property_ranges": {
                n: [float(lo), float(hi)] for n, lo, hi in zip(pset.names, pset.low, pset.high)
            },
            "files": FILES,
            "estimator_id": weights_id(load_estimator(folder / FILES["estimator"], task)),
        },
    )


def load_bundle(folder, task):
    """Load and cross-check a checkpoint folder (layout in the module doc) -> PolicyBundle."""
    folder = Path(folder)
    manifest = folder / "bundle.json"
    if not folder.is_dir():
        raise BundleError(f"checkpoint folder {folder}: no such folder")
    if not manifest.is_file():
        raise BundleError(f"checkpoint folder {folder}: no bundle.json (not a checkpoint folder?)")
    try:
        m = read_schema_json(manifest, SCHEMA, SCHEMA_VERSION)
    except ValueError as err:
        raise BundleError(str(err)) from err
    if m["task"] != task:
        raise BundleError(f"{manifest}: checkpoints are for task {m['task']!r}, not {task!r}")
    names = property_set(task).names
    if tuple(m["property_names"]) != tuple(names):
        raise BundleError(f"{manifest}: property names {m['property_names']} do not match {list(names)}")
    _check_property_ranges(manifest, m, property_set(task))
    try:
        physics = PhysicsConfig(**m.get("physics", {}))
    except (TypeError, ValueError) as err:
        raise BundleError(f"{manifest}: physics {m.get('physics')}: {err}") from err
    for key, name in FILES.items():
        if not (folder / name).is_file():
            raise BundleError(f"checkpoint folder {folder}: missing {name} ({key})")
    est_path = folder / FILES["estimator"]
    estimator = load_estimator(est_path, task)
    est_id = weights_id(estimator)
    if est_id != m["estimator_id"]:
        raise BundleError(f"{est_path}: weights hash {est_id} differs from bundle.json's {m['estimator_id']}")
    try:
        th = load_thresholds(folder / FILES["uncertainty_thresholds"], names=names, estimator_id=est_id)
        sens = load_sensitivity(folder / FILES["sensitivity"], names=names)
    except ValueError as err:
        raise BundleError(str(err)) from err
    _check_switch_rule(folder, m, th.thresholds, task)
    return PolicyBundle(
        task,
        load_task_policy(folder / FILES["task_policy"], task),
        load_exploration_policy(folder / FILES["exploration_policy"], task),
        estimator,
        th.thresholds,
        float(m["time_cap_s"]),
        est_id,
        str(folder),
        float(m.get("min_exploration_time_s", 0.0)),
        np.array([np.inf if ps.saturated else ps.threshold for ps in sens.properties], dtype=float),
        physics,
    )


def _check_property_ranges(manifest_path, manifest, pset):
    """BundleError when the bundle's networks were trained on other property ranges than the
    library's (their normalisation would be wrong). Bundles written before bundle.json recorded
    the ranges are not checked."""
    ranges = manifest.get("property_ranges")
    if ranges is None:
        return
    differ = [
        f"{n}: bundle [{ranges[n][0]:g}, {ranges[n][1]:g}], library [{lo:g}, {hi:g}]"
        for n, lo, hi in zip(pset.names, pset.low, pset.high)
        if n in ranges and not np.allclose(ranges[n], [lo, hi], rtol=0, atol=1e-9)
    ]
    if differ:
        raise BundleError(f"{manifest_path}: trained on other property ranges ({'; '.join(differ)})")


def _check_switch_rule(folder, manifest, thresholds, task):
    """BundleError for a switch rule that cannot work: no finite uncertainty threshold, or a
    time cap [s] shorter than one control step."""
    if not np.any(np.isfinite(thresholds)):
        raise BundleError(
            f"{folder / FILES['uncertainty_thresholds']}: every threshold is null (+inf), so the "
            "uncertainty gates no property and only the time cap would ever switch (was every "
            "property saturated in sensitivity.json?)"
        )
    dt = get_task(task).control_dt
    if not float(manifest["time_cap_s"]) >= dt:
        raise BundleError(
            f"{folder / 'bundle.json'}: time_cap_s {manifest['time_cap_s']:g} s is shorter than one "
            f"control step ({dt:g} s): exploration would end before it began"
        )
