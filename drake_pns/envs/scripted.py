"""A scripted poke-then-strike policy on observations (numpy, batched). It drives the
throughput benchmark and the pre-training demo so that contact is really simulated: it pokes
the object gently for 0.5 s, backs off for 0.5 s, then lines up behind it and strikes it
towards the target at a fixed speed."""

import numpy as np

from drake_pns import layout

POKE_SPEED = 0.3  # [m/s]
STRIKE_SPEED = 1.0  # [m/s]
APPROACH_SPEED = 0.8  # [m/s]


def scripted_action(task, obs, goal, t):
    """obs (n, 5), goal (n, 2), t (n,) time since reset [s] -> normalised actions (n, 2)."""
    L = layout.LAYOUTS[task]
    obj, pusher = obs[:, 0:2], obs[:, 3:5]
    to_obj = obj - pusher
    to_obj /= np.maximum(np.linalg.norm(to_obj, axis=1, keepdims=True), 1e-6)
    aim = goal - obj
    aim /= np.maximum(np.linalg.norm(aim, axis=1, keepdims=True), 1e-6)
    half = layout.PUCK_RADIUS if task == "striking" else 0.5 * layout.BOX_SIZE[0]
    behind = obj - aim * (half + layout.PUSHER_RADIUS + 0.03)
    to_behind = behind - pusher
    dist_behind = np.linalg.norm(to_behind, axis=1, keepdims=True)
    v = np.where(
        (t < 0.5)[:, None], POKE_SPEED * to_obj,
        np.where((t < 1.0)[:, None], -POKE_SPEED * to_obj,
                 np.where(dist_behind > 0.01, APPROACH_SPEED * to_behind / np.maximum(dist_behind, 1e-6),
                          STRIKE_SPEED * aim)))
    # Stop short of the workspace edge: leaving it ends the episode as a failure.
    near_edge = pusher[:, 0] > L.pusher_workspace.x_max - 0.04
    v = np.where(near_edge[:, None], 0.0, v)
    if task == "edge_pushing":
        v = np.clip(v, -0.4, 0.4)
    return v / L.max_pusher_speed


class ScriptedPolicy:
    """Picklable numpy policy for VecEnv.rollout: policy(obs, goal, t) -> actions."""

    def __init__(self, task):
        self.task = task

    def __call__(self, obs, goal, t):
        return scripted_action(self.task, obs, goal, t)
