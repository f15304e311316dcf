"""Typed configuration: stdlib dataclasses, loaded from YAML with unknown keys rejected.

Configs are frozen: code that receives one never mutates it; `dataclasses.replace` makes a
changed copy. A YAML file is laid over a base config (`load_config(..., base=...)`): the keys it
gives replace the base's, the rest keep the base's values, so files can be layered. Every bad
file, key or value is a ConfigError naming the file and the key's dotted path. `dump_config`
writes the resolved config (every field) next to every run and checkpoint.
"""

import typing
from dataclasses import asdict, dataclass, fields, is_dataclass, replace
from pathlib import Path

import yaml

from drake_pns.layout import CONTROL_HZ
from drake_pns.tasks import CARTPOLE, TASKS

OBJECT_JOINTS = ("planar", "free")  # EnvConfig.object_joint: the training object's joints
OBJECT_FEET = ("rings", "area")  # EnvConfig.object_feet: the free training object's contact feet


def _divides(step, period):
    """Whether `period` is a whole number (>= 1) of `step`s (both [s]), to 1e-9 relative."""
    n = round(period / step)
    return n >= 1 and abs(n * step - period) <= 1e-9 * period


class ConfigError(ValueError):
    """A config file or override with an unknown key or a bad value."""


PROBES = ("hit", "soft")
"""The canonical probe's kinds (EnvConfig.probe, envs/scripted.ProbePolicy)."""


@dataclass(frozen=True)
class EnvConfig:
    """One training environment (Striking, Edge Pushing or CartPole). Reasons for the values
    the tasks use: docs/DESIGN.md ("The pipeline")."""

    task: str = "striking"
    """'striking', 'edge_pushing' or 'cartpole' (CartPole ignores the object/pusher fields)."""
    randomize_initial_state: bool = False
    """Perturb the object and pusher start, so the task policy also learns to act from scenes
    moved by exploration."""
    object_xy_noise: float = 0.03
    """Half-width of the uniform perturbation of the object's start position [m]."""
    object_x_extra: float = 0.0
    """Extends the upper end of the object's start x perturbation [m]: x in [-noise, noise +
    extra] (+x points to the target), so the task policy also learns to strike an object resting
    further ahead."""
    object_yaw_range: float = 3.141592653589793
    """Half-width of the uniform perturbation of the object's start yaw [rad]."""
    pusher_xy_noise: float = 0.05
    """Half-width of the uniform perturbation of the pusher's start position [m]."""
    goal_conditioned: bool = False
    """Sample the target from the task's target region instead of the fixed target."""
    observation_noise: bool = True
    """Add the paper's step-wise and episodic Gaussian observation noise."""
    horizon_steps: int = 0
    """Episode length [control steps]; 0 uses the task's default (300)."""
    closeness_bonus: float = 0.0
    """Task-policy reward shaping (0 = the paper's rewards only): at an episode end that is not
    a failure, add closeness_bonus x max(0, 0.5 m - distance to the target [m]). Success is
    still the paper's criterion."""
    progress_bonus: float = 0.0
    """Task-policy reward shaping: at an episode end that is not a failure, add progress_bonus x
    max(0, d_start - d_end), the distance to the target gained over the episode [m]. Unlike
    closeness_bonus it pays nothing for leaving the object where it started."""
    dense_progress: float = 0.0
    """Task-policy reward shaping: every step adds dense_progress x (d_before - d_after), the
    object's distance to the target gained in that step [m] (negative when it moves away). Over
    an episode it sums to dense_progress x (d_start - d_end), like progress_bonus, but arrives
    when the object moves, and costs nothing for waiting (no per-step cost, which would make a
    deliberate failure cheaper than waiting). Success is still the paper's criterion."""
    stall_truncate_steps: int = 0
    """Training only (0 = off, the paper's episodes): truncate a task episode as a time-out
    (value bootstrapped, not a failure) once the object has moved and then rested for this many
    consecutive control steps without a success or failure deciding the episode. Evaluation
    always runs the full horizon."""
    mode: str = "task"
    """'task': the task's rewards and endings (drake_pns.envs.task_rules.evaluate_step);
    'exploration': exploration episodes (task_rules.evaluate_exploration_step): no task reward,
    failure when the pusher leaves its workspace or the object leaves the exploration box."""
    exploration_max_displacement: float = 0.06
    """Exploration box: the object must stay within this distance per axis of its start [m]
    (the task policy is trained from starts perturbed by as much, TaskPolicyConfig)."""
    exploration_max_forward: float = 0.0
    """Exploration box in +x (towards the target) [m]; 0 = exploration_max_displacement (a
    symmetric box). A longer forward reach leaves room for a poke that lets the object slide
    freely."""
    exploration_start_probability: float = 0.0
    """Task mode (training): the fraction of episodes that begin where the canonical probe
    (envs/scripted.ProbePolicy: the poke the exploration policy is warm-started to imitate)
    leaves the scene after a uniformly drawn number of control steps in [0,
    exploration_start_max_s]: the object possibly still sliding or spinning, the pusher where
    the probe put it. The paper trains the task policy from randomised starts "to enable safe
    task execution in scenes perturbed by exploration"; this draws them from what exploration
    does. The probe's steps are simulated before the episode begins (no reward, not in its
    horizon). Needs one plant per environment (the free object's default)."""
    exploration_start_max_s: float = 2.5
    """Longest probe before an exploration start [s] (the exploration time cap)."""
    probe: str = "hit"
    """The canonical probe (envs/scripted.ProbePolicy), where exploration starts begin and the
    exploration stage's warm start imitates and trains the estimator on: 'hit' (the pusher
    drives into the object at the probe speed; every checkpoint until 2026-12-21) or 'soft' (it
    touches the object at a creep and speeds up in contact, so the object's slide does not
    depend on its restitution). Set it as PipelineConfig.probe for a whole run."""
    object_joint: str = "planar"
    """Training scene's object (scene/training.py, docs/PHYSICS.md): 'planar' (z prismatic +
    planar joints: no roll or pitch, contact loads shared equally by its feet whatever the CoM)
    or 'free' (a 6-DoF body on a disc/grid of contact spheres: the loads follow the CoM; a
    tipped object ends the episode as a failure)."""
    object_feet: str = "rings"
    """The free training object's contact spheres (scene/training.py, docs/PHYSICS.md): 'rings'
    (the puck on rings reaching its rim, the box on a 3 x 3 grid to its edges; the pusher touches
    the object's whole side: both tasks' checkpoints until 2026-12-21) or 'area' (both shipped
    bundles': spread evenly over the footprint, so the table's friction acts about the CoM
    with the lever arm of the hydroelastic puck and of a rigid box on a uniform layer, and a
    thin band at mid-height is all the pusher touches, where the hydroelastic contact's
    centroid lies). 'area' needs object_joint 'free' and its own restitution
    calibration."""
    arm_response: bool = False
    """The pusher answers its commands as the deployed iiwa's tip does (delay, speed ceiling per
    lane and direction, acceleration: scene/arm_response.py, measured by `pns calibrate arm` into
    models/calibration/arm_response.json), so a policy learns what the arm can do; False: the
    pusher tracks its command within a control step."""
    time_step: float = 0.0
    """Training plant's time step [s]; 0 = the scene's default (1/72 s). Must divide the 1/24 s
    control step into a whole number of plant steps (e.g. 1/72, 1/120, 1/144 s)."""

    def __post_init__(self):
        if self.mode not in ("task", "exploration"):
            raise ConfigError(f"EnvConfig.mode: unknown mode {self.mode!r}; use task or exploration")
        if self.exploration_max_displacement <= 0:
            raise ConfigError(
                f"EnvConfig.exploration_max_displacement must be > 0, got {self.exploration_max_displacement}"
            )
        if self.object_joint not in OBJECT_JOINTS:
            raise ConfigError(
                f"EnvConfig.object_joint: unknown {self.object_joint!r}; use {' or '.join(OBJECT_JOINTS)}"
            )
        if self.object_feet not in OBJECT_FEET:
            raise ConfigError(
                f"EnvConfig.object_feet: unknown {self.object_feet!r}; use {' or '.join(OBJECT_FEET)}"
            )
        if self.object_feet != "rings" and self.object_joint != "free":
            raise ConfigError(
                f"EnvConfig.object_feet: {self.object_feet!r} feet need object_joint 'free', not {self.object_joint!r}"
            )
        if self.time_step < 0 or (self.time_step > 0 and not _divides(self.time_step, 1.0 / CONTROL_HZ)):
            raise ConfigError(
                f"EnvConfig.time_step must be 0 (default) or divide 1/{CONTROL_HZ:g} s into whole steps, "
                f"got {self.time_step} s"
            )
        if not 0.0 <= self.exploration_start_probability <= 1.0:
            raise ConfigError(
                f"EnvConfig.exploration_start_probability must lie in [0, 1], got {self.exploration_start_probability}"
            )
        if self.exploration_start_max_s < 0:
            raise ConfigError(
                f"EnvConfig.exploration_start_max_s must be >= 0, got {self.exploration_start_max_s}"
            )
        if self.probe not in PROBES:
            raise ConfigError(f"EnvConfig.probe: {self.probe!r}; one of {', '.join(PROBES)}")
        if self.exploration_max_forward < 0:
            raise ConfigError(
                f"EnvConfig.exploration_max_forward must be >= 0, got {self.exploration_max_forward}"
            )
        if self.task not in (*TASKS, CARTPOLE):
            raise ConfigError(
                f"EnvConfig.task: unknown task {self.task!r}; use {', '.join((*TASKS, CARTPOLE))}"
            )
        for name in ("object_xy_noise", "object_x_extra", "object_yaw_range", "pusher_xy_noise"):
            if getattr(self, name) < 0:
                raise ConfigError(f"EnvConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.dense_progress < 0:
            raise ConfigError(f"EnvConfig.dense_progress must be >= 0, got {self.dense_progress}")
        if self.progress_bonus < 0:
            raise ConfigError(f"EnvConfig.progress_bonus must be >= 0, got {self.progress_bonus}")
        if self.closeness_bonus < 0:
            raise ConfigError(f"EnvConfig.closeness_bonus must be >= 0, got {self.closeness_bonus}")
        if self.stall_truncate_steps < 0:
            raise ConfigError(f"EnvConfig.stall_truncate_steps must be >= 0, got {self.stall_truncate_steps}")
        if self.horizon_steps < 0:
            raise ConfigError(f"EnvConfig.horizon_steps must be >= 0, got {self.horizon_steps}")


@dataclass(frozen=True)
class VecEnvConfig:
    """The vectorised runner."""

    env: EnvConfig = EnvConfig()
    """The environment every one of them runs."""
    num_envs: int = 64
    """Total environments across all workers."""
    num_workers: int = 0
    """Worker processes; 0 = one per CPU core."""
    seed: int = 0
    """The one seed all environment randomness flows from."""
    envs_per_plant: int = 0
    """Training scenes simulated as copies in one plant (one Simulator); 0 = by the scene
    (`plant_copies`: 4 for the planar object, 1 for the free one, both measured fastest per
    environment step; docs/PHYSICS.md); 1 gives every environment its own diagram."""

    def __post_init__(self):
        if self.envs_per_plant < 0:
            raise ConfigError(f"VecEnvConfig.envs_per_plant must be >= 0, got {self.envs_per_plant}")
        if self.num_envs < 1:
            raise ConfigError(f"VecEnvConfig.num_envs must be >= 1, got {self.num_envs}")
        if self.num_workers < 0:
            raise ConfigError(f"VecEnvConfig.num_workers must be >= 0, got {self.num_workers}")


PLANT_COPIES = {"planar": 4, "free": 1}
"""Copies per plant that run fastest per environment step (measured, pushing, 2026-12-15):
planar 1/72 s 2,770 env steps/s per core with 4 copies vs 1,440 with 1; free 1/168 s 870 with
1, 710 with 2, 540 with 4 (TAMSI's dense solve over all copies' contacts grows faster than
linearly with the 12 feet per puck)."""


def plant_copies(config):
    """Copies per plant a VecEnvConfig asks for (its envs_per_plant, 0 = by the scene)."""
    return config.envs_per_plant or PLANT_COPIES[config.env.object_joint]


def check_plant_copies(config, where="VecEnvConfig"):
    """ConfigError for a VecEnvConfig whose environments must own their plant but share one:
    an exploration start simulates a probe at reset. Checked where the physics is final (the
    pipeline's resolved stages, VecEnv), not when a stage's section is read (its object joint
    comes from PipelineConfig.physics later)."""
    if config.env.exploration_start_probability > 0 and plant_copies(config) > 1:
        raise ConfigError(
            f"{where}: env.exploration_start_probability > 0 simulates a probe at reset, which needs one "
            f"plant per environment (envs_per_plant: 1, or physics.object_joint: free), not {plant_copies(config)}"
        )


@dataclass(frozen=True)
class PhysicsConfig:
    """The training scene's physics, one definition for a whole run: the pipeline writes it
    into every stage's environment (PipelineConfig.resolved), the deploy folder's bundle.json
    records it, and evaluating a bundle in the training simulator uses it. Fields as the
    EnvConfig fields of the same names (docs/PHYSICS.md)."""

    object_joint: str = "planar"
    """'planar' (no roll or pitch; the shipped checkpoints of 2026-12-14) or 'free'."""
    time_step: float = 0.0
    """Training plant's time step [s]; 0 = 1/72 s."""
    arm_response: bool = False
    """The training pusher answers commands as the deployed arm (EnvConfig.arm_response)."""
    object_feet: str = "rings"
    """The free object's contact spheres and pusher contact (EnvConfig.object_feet)."""

    def __post_init__(self):
        # the same checks
        EnvConfig(object_joint=self.object_joint, time_step=self.time_step, object_feet=self.object_feet)

    FIELDS = ("object_joint", "time_step", "arm_response", "object_feet")

    def apply(self, env):
        """`env` (an EnvConfig) with this physics."""
        return replace(env, **{f: getattr(self, f) for f in self.FIELDS})

    @classmethod
    def of(cls, env):
        return cls(**{f: getattr(env, f) for f in cls.FIELDS})

    def to_dict(self):
        return {f: getattr(self, f) for f in self.FIELDS}


def from_dict(cls, data, path="", *, base=None, source=None):
    """Build dataclass `cls` from a mapping laid over `base` (an instance of `cls`; default
    `cls()`): a key given replaces base's value, a nested mapping is laid over base's nested
    config the same way, a key not given keeps base's value. Every error is a ConfigError
    naming the key's dotted path and `source` (the file it came from): an unknown key, a value
    of the wrong type, or a value the dataclass rejects (its ValueError / TypeError)."""
    base = cls() if base is None else base
    where = path or cls.__name__
    if data is None:
        return base
    if not isinstance(data, dict):
        raise _error(source, where, f"expected a mapping, got {type(data).__name__}")
    known = [f.name for f in fields(cls)]
    unknown = sorted(set(data) - set(known), key=str)
    if unknown:
        raise _error(source, where, f"unknown key {unknown[0]!r}; known keys: {', '.join(known)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        t, sub = hints[key], f"{path}.{key}" if path else key
        if is_dataclass(t):
            kwargs[key] = from_dict(t, value, sub, base=getattr(base, key), source=source)
        else:
            kwargs[key] = _coerce(t, value, sub, source)
    try:
        return replace(base, **kwargs)
    except (ValueError, TypeError) as err:
        raise _error(source, _culprit(base, kwargs, path) or where, err) from err


def _culprit(base, kwargs, path):
    """The dotted path of the one key whose value alone makes the dataclass reject `kwargs`, or
    None when no single key does (a check across fields)."""
    for key, value in kwargs.items():
        try:
            replace(base, **{key: value})
        except (ValueError, TypeError):
            return f"{path}.{key}" if path else key
    return None


def _error(source, where, message):
    return ConfigError(f"{source}: {where}: {message}" if source else f"{where}: {message}")


def _coerce(t, value, where, source=None):
    """`value` as type `t`, or a ConfigError naming `where` (a YAML int is a valid float)."""
    if t is bool:
        if not isinstance(value, bool):
            raise _error(source, where, f"expected true/false, got {value!r}")
        return value
    if t is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _error(source, where, f"expected an integer, got {value!r}")
        return value
    if t is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _error(source, where, f"expected a number, got {value!r}")
        return float(value)
    if t is str:
        if not isinstance(value, str):
            raise _error(source, where, f"expected a string, got {value!r}")
        return value
    if t is tuple:  # YAML writes tuples as lists
        if not isinstance(value, (list, tuple)):
            raise _error(source, where, f"expected a list, got {value!r}")
        return tuple(value)
    return value


def load_config(cls, path=None, text=None, *, base=None):
    """Load `cls` from a YAML file and/or YAML text laid over `base` (default `cls()`; see
    from_dict): the file's keys replace base's, the text's keys replace the file's."""
    config = cls() if base is None else base
    if path is not None:
        config = from_dict(cls, read_yaml(path), base=config, source=str(path))
    if text:
        config = from_dict(cls, parse_yaml(text, "<text>"), base=config, source="<text>")
    return config


def read_yaml(path):
    """The YAML mapping in file `path`; a missing or unreadable file or invalid YAML is a
    ConfigError naming the file."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the config file: {err.strerror}") from None
    return parse_yaml(text, str(path))


def parse_yaml(text, source):
    """YAML `text` parsed; invalid YAML is a ConfigError naming `source` and the position."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err)
        raise ConfigError(f"{source}: invalid YAML{at}: {problem}") from None


def config_yaml(config):
    """The YAML text of `config`: every field, in declaration order (what dump_config writes)."""
    return yaml.safe_dump(asdict(config), sort_keys=False)


def dump_config(config, path):
    """Write `config` as YAML (config_yaml's text; atomically)."""
    from drake_pns.io import atomic_open

    with atomic_open(path) as f:
        f.write(config_yaml(config))
