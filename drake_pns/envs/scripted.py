"""A scripted poke-then-strike policy on observations (numpy, batched). It drives the
throughput benchmark and the pre-training demo so that contact is really simulated: it pokes
the object gently for 0.5 s, backs off for 0.5 s, then lines up behind it and strikes it
towards the target at a fixed speed."""

import numpy as np

from drake_pns import layout
from drake_pns.config import PROBES
from drake_pns.tasks import get_task

POKE_SPEED = 0.3  # [m/s]
STRIKE_SPEED = 1.0  # [m/s]
APPROACH_SPEED = 0.8  # [m/s]


GENTLE_SPEED = 0.4
"""Per-axis speed limit [m/s] where the object can fall off the table (Edge Pushing)."""


def scripted_action(task, obs, goal, t):
    """obs (n, 5), goal (n, 2), t (n,) time since reset [s] -> normalised actions (n, 2);
    `task`: a Task or its name."""
    task = get_task(task)
    L = task.layout
    obj, pusher = obs[:, 0:2], obs[:, 3:5]
    to_obj = obj - pusher
    to_obj /= np.maximum(np.linalg.norm(to_obj, axis=1, keepdims=True), 1e-6)
    aim = goal - obj
    aim /= np.maximum(np.linalg.norm(aim, axis=1, keepdims=True), 1e-6)
    behind = obj - aim * (task.object.half_extent + layout.PUSHER_RADIUS + 0.03)
    to_behind = behind - pusher
    dist_behind = np.linalg.norm(to_behind, axis=1, keepdims=True)
    v = np.where(
        (t < 0.5)[:, None],
        POKE_SPEED * to_obj,
        np.where(
            (t < 1.0)[:, None],
            -POKE_SPEED * to_obj,
            np.where(
                dist_behind > 0.01,
                APPROACH_SPEED * to_behind / np.maximum(dist_behind, 1e-6),
                STRIKE_SPEED * aim,
            ),
        ),
    )
    # Stop short of the workspace edge: leaving it ends the episode as a failure.
    near_edge = pusher[:, 0] > L.pusher_workspace.x_max - 0.04
    v = np.where(near_edge[:, None], 0.0, v)
    if task.object_can_fall:
        v = np.clip(v, -GENTLE_SPEED, GENTLE_SPEED)
    return v / L.max_pusher_speed


class ScriptedPolicy:
    """Picklable numpy policy for VecEnv.rollout: policy(obs, goal, t) -> actions."""

    def __init__(self, task):
        self.task = task

    def __call__(self, obs, goal, t):
        return scripted_action(self.task, obs, goal, t)


# -- probes: the exploration stage's warm start (training/exploration_stage.py) ---------------
PROBE_SPEED = 0.3
"""Speed of the canonical probe [m/s] (the one the exploration policy is warm-started to imitate)."""
PROBE_PUSH = 0.02
"""How far the probe carries the object past first contact before it stops [m]."""
PROBE_PAUSE_STEPS = 2
"""Control steps the pusher stays still after the poke before it retreats."""
PROBE_RETREAT_SPEED = 0.2
"""Speed of the retreat to the pusher's start [m/s]: the task policy was trained from the pusher
well behind the object (measured: an explorer that stayed at the puck after its poke halved the
one-shot success of one that backed off, 0.48 vs 0.64)."""


PROBE_SOFT_GAP = 0.01
"""Soft probe (EnvConfig.probe "soft"): the fast approach stops this short of contact [m]."""
PROBE_CREEP_SPEED = 0.1
"""Soft probe: the speed at which the pusher closes the last gap and touches the object [m/s]."""
PROBE_RAMP_STEPS = 4
"""Soft probe: control steps over which the pusher, in contact, speeds up from the creep to the
probe speed before it stops dead (at 0.3 m/s it carries the object 3.75 cm; over 2 steps the
object's slide still depends on its restitution, measured)."""


class ProbePolicy:
    """Open-loop pokes, one per episode, batched (numpy): from the episode's first observation
    the pusher drives towards the object centre (direction rotated by `angle` [rad]) at `speed`
    [m/s] until it has carried the object PROBE_PUSH past contact, then stops dead, so the
    object slides free and decelerates by its dynamic friction alone; after PROBE_PAUSE_STEPS
    it backs off along the same line at PROBE_RETREAT_SPEED to where it started, then stays.
    `speed` and `angle` are per environment; `resample` draws new ones for the environments
    whose episode restarts.

    `kind` "soft": the pusher touches the object at PROBE_CREEP_SPEED (the fast approach stops
    PROBE_SOFT_GAP short of contact) and speeds up to `speed` in contact over PROBE_RAMP_STEPS
    before it stops dead. The object then leaves at the pusher's speed, not at up to (1 + e)
    times it, so its slide, v^2 / (2 mu_d g), reads the friction without the restitution in it
    (at 0.3 m/s a "hit" carries a mu_d 0.1 puck of e = 0.16 47 % further than one of e = 0, a
    soft probe both the same distance to a tenth of a millimetre; docs/EXPERIMENTS.md, session
    14)."""

    def __init__(
        self, task, num_envs, control_dt, speed_range=(PROBE_SPEED, PROBE_SPEED), angle_range=0.0, kind="hit"
    ):
        task = get_task(task)
        if kind not in PROBES:
            raise ValueError(f"ProbePolicy kind: {kind!r}; one of {', '.join(PROBES)}")
        self.max_speed = task.layout.max_pusher_speed
        self.reach = task.object.half_extent + layout.PUSHER_RADIUS
        self.dt = control_dt
        self.speed_range, self.angle_range = tuple(speed_range), float(angle_range)
        self.kind = kind
        self.direction = np.zeros((num_envs, 2))
        self.schedule = np.zeros((num_envs, 0))  # signed speed along `direction` per step [m/s]
        self.push_steps = np.zeros(num_envs, dtype=int)  # steps forward, until it stops dead
        self.speed = np.zeros(num_envs)
        self.step_index = np.zeros(num_envs, dtype=int)

    def resample(self, rng, obs, mask):
        """Start a new probe in the environments `mask` (n,) bool from their first observation."""
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        to_obj = obs[idx, 0:2] - obs[idx, 3:5]
        dist = np.linalg.norm(to_obj, axis=1)
        base = np.arctan2(to_obj[:, 1], to_obj[:, 0])
        ang = base + rng.uniform(-self.angle_range, self.angle_range, size=idx.size)
        speed = rng.uniform(*self.speed_range, size=idx.size)
        self.direction[idx] = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        self.speed[idx] = speed
        rows = [self._schedule(c, v) for c, v in zip(dist - self.reach, speed)]
        width = max(self.schedule.shape[1], *(len(r) for r, _ in rows))
        if width > self.schedule.shape[1]:
            self.schedule = np.pad(self.schedule, ((0, 0), (0, width - self.schedule.shape[1])))
        self.schedule[idx] = 0.0
        for i, (r, push) in zip(idx, rows):
            self.schedule[i, : len(r)] = r
            self.push_steps[i] = push
        self.step_index[idx] = 0

    def _schedule(self, contact, speed):
        """(the signed speeds [m/s] along the probe's line per step, the steps forward) of one
        probe whose pusher starts `contact` [m] short of touching the object."""
        dt = self.dt
        if self.kind == "hit":
            push = [speed] * int(np.ceil(max(contact + PROBE_PUSH, 0.0) / (speed * dt)))
        else:
            fast = int(max(contact - PROBE_SOFT_GAP, 0.0) // (speed * dt))
            gap = max(contact - fast * speed * dt, 0.0)
            creep = int(np.ceil(gap / (PROBE_CREEP_SPEED * dt)))
            ramp = np.linspace(PROBE_CREEP_SPEED, speed, PROBE_RAMP_STEPS + 1)[1:].tolist()
            push = [speed] * fast + [PROBE_CREEP_SPEED] * creep + ramp
        retreat = int(np.round(sum(push) * dt / (PROBE_RETREAT_SPEED * dt)))
        return np.array(push + [0.0] * PROBE_PAUSE_STEPS + [-PROBE_RETREAT_SPEED] * retreat), len(push)

    def __call__(self):
        """The normalised actions (n, 2) of the current step; advances each probe by one step."""
        k = self.step_index
        width = self.schedule.shape[1]
        s = self.schedule[np.arange(len(k)), np.minimum(k, width - 1)] if width else np.zeros(len(k))
        s = np.where(k < width, s, 0.0)
        self.step_index += 1
        return s[:, None] * self.direction / self.max_speed
