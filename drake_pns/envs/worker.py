"""The worker side of the vectorised runner: a batch of environments stepped together, with
automatic reset. numpy and Drake only: this module never imports torch (checked by a test)."""

import os

import numpy as np

from drake_pns.config import plant_copies
from drake_pns.envs.drake_env import ManipulationEnv
from drake_pns.tasks import CARTPOLE

NO_GOAL = np.zeros(0)


def make_env(env_config):
    """The single environment for a task (EnvConfig)."""
    if env_config.task == CARTPOLE:
        from drake_pns.envs.cartpole import CartPoleEnv

        return CartPoleEnv(observation_noise=env_config.observation_noise)
    return ManipulationEnv(env_config)


def group_bounds(start, stop, group_size):
    """Groups of environments that share a plant: consecutive global indices, aligned to
    multiples of group_size, so the grouping (and hence every result) does not depend on how
    environments are split across workers."""
    edges = sorted({start, stop, *range((start // group_size + 1) * group_size, stop, group_size)})
    return list(zip(edges[:-1], edges[1:]))


class _Group:
    """Environments whose scenes are copies in one plant, stepped by one Simulator."""

    def __init__(self, env_config, size):
        from drake_pns.scene.sim import SceneGroup

        self.sim = SceneGroup(
            env_config.task,
            "training",
            copies=size,
            object_joint=env_config.object_joint,
            object_feet=env_config.object_feet,
            time_step=env_config.time_step or None,
        )
        self.sim.full_reset()
        self.envs = [ManipulationEnv(env_config, slot=slot) for slot in self.sim.slots]

    def step(self, actions):
        from drake_pns.scene.sim import SimulationDiverged

        for env, a in zip(self.envs, actions):
            env.apply_action(a)
        try:
            self.sim.advance(self.envs[0].control_dt)
        except SimulationDiverged as err:
            # One copy's failure stops the shared step: every episode of the group ends as a
            # failure and the whole group restarts from the model defaults.
            results = [env.diverged(err) for env in self.envs]
            self.sim.full_reset()
            return results
        return [env.finish_step() for env in self.envs]


def env_rngs(seed, num_envs):
    """One Generator per environment, from the one seed; independent of the worker count."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(num_envs)]


class EnvBatch:
    """Environments [start, stop) of a VecEnv, stepped in this process."""

    def __init__(self, config, start, stop):
        copies = plant_copies(config)
        if config.env.task == CARTPOLE or copies == 1:
            self.groups = None
            self.envs = [make_env(config.env) for _ in range(start, stop)]
        else:
            self.groups = [_Group(config.env, b - a) for a, b in group_bounds(start, stop, copies)]
            self.envs = [env for g in self.groups for env in g.envs]
        self.rngs = env_rngs(config.seed, config.num_envs)[start:stop]
        self.episode_steps = np.zeros(len(self.envs), dtype=np.int64)
        self._last_obs = None  # observations after the last reset/step, for rollout()

    def _step_all(self, actions, active):
        """Step results per environment; None where `active` leaves it out (a group of plant
        copies steps while any of its environments is active)."""
        if self.groups is None:
            return [env.step(a) if on else None for env, a, on in zip(self.envs, actions, active)]
        results, i = [], 0
        for g in self.groups:
            n = len(g.envs)
            results += g.step(actions[i : i + n]) if active[i : i + n].any() else [None] * n
            i += n
        return results

    def reset(self):
        obs = np.stack([e.reset(r) for e, r in zip(self.envs, self.rngs)])
        self.episode_steps[:] = 0
        self._last_obs = obs
        return obs, self.privileged()

    def privileged(self):
        return {
            "properties": np.stack([e.properties for e in self.envs]),
            "goal": np.stack([getattr(e, "target", NO_GOAL) for e in self.envs]),
        }

    def step(self, actions, active=None):
        """One control step of every environment (automatic reset where an episode ends) ->
        (obs, info). `active` (n,) bool: the environments whose results the caller still
        needs; the others may be left where they are (their obs repeated, reward 0, not done)
        and must not be relied on afterwards. Every active environment's result is what it
        would be without the mask."""
        n = len(self.envs)
        active = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool).reshape(n)
        obs = np.zeros((n, self.envs[0].obs_dim))
        actions = np.asarray(actions).reshape(n, self.envs[0].action_dim)
        out = {
            k: np.zeros(n, dtype=dt)
            for k, dt in (
                ("reward", float),
                ("done", bool),
                ("time_out", bool),
                ("success", bool),
                ("failure", bool),
                ("diverged", bool),
                ("episode_length", np.int64),
            )
        }
        stepped = self.privileged()  # properties/goal of the episodes that take this step
        for i, (env, rng, r) in enumerate(zip(self.envs, self.rngs, self._step_all(actions, active))):
            if r is None:  # left out: where it was
                obs[i] = self._last_obs[i]
                continue
            self.episode_steps[i] += 1
            out["reward"][i] = r.reward
            done = r.terminated or r.truncated
            out["done"][i], out["time_out"][i] = done, r.truncated
            out["success"][i], out["failure"][i], out["diverged"][i] = r.success, r.failure, r.diverged
            if done:
                out["episode_length"][i] = self.episode_steps[i]
                self.episode_steps[i] = 0
                obs[i] = env.reset(rng)
            else:
                obs[i] = r.obs
        out["stepped_properties"] = stepped["properties"]
        out["stepped_goal"] = stepped["goal"]
        out.update(self.privileged())
        self._last_obs = obs
        return obs, out

    def step_some(self, request):
        """step() with request = (actions, active)."""
        return self.step(*request)

    def rollout(self, request):
        """Run `steps` control steps with a numpy policy inside this process (no message per
        step). request = (policy, steps); policy(obs (n, obs_dim), goal (n, g), t (n,) [s])
        -> actions (n, action_dim). Returns stacked arrays of shape (steps, n, ...)."""
        policy, steps = request
        obs = self._last_obs if self._last_obs is not None else self.reset()[0]
        dt = self.envs[0].control_dt
        traj = {
            "obs": [],
            "actions": [],
            "reward": [],
            "done": [],
            "success": [],
            "failure": [],
            "diverged": [],
        }
        for _ in range(steps):
            goal = np.stack([getattr(e, "target", NO_GOAL) for e in self.envs])
            actions = policy(obs, goal, self.episode_steps * dt)
            traj["obs"].append(obs)
            traj["actions"].append(actions)
            obs, out = self.step(actions)
            for k in ("reward", "done", "success", "failure", "diverged"):
                traj[k].append(out[k])
        return {k: np.stack(v) for k, v in traj.items()}


def serve(batch, cmd, payload):
    """One request to an EnvBatch -> (status, reply): the protocol of the worker processes
    (worker_main) and of the Ray actors (vec_env)."""
    try:
        if cmd == "reset":
            return "ok", batch.reset()
        if cmd == "step":
            return "ok", batch.step(payload)
        if cmd == "step_some":
            return "ok", batch.step_some(payload)
        if cmd == "rollout":
            return "ok", batch.rollout(payload)
        if cmd == "modules":
            import sys

            return "ok", sorted(sys.modules)
        if cmd == "close":
            return "ok", None
        return "error", f"unknown worker command {cmd!r}"
    except Exception as err:
        return "error", repr(err)


def worker_main(conn, config, start, stop):
    """Serve 'reset', 'step', 'step_some', 'rollout', 'modules' and 'close' requests on `conn` for
    environments [start, stop)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        batch = EnvBatch(config, start, stop)
        conn.send(("ready", None))
    except Exception as err:  # report construction errors to the learner instead of hanging
        conn.send(("error", repr(err)))
        return
    while True:
        cmd, payload = conn.recv()
        conn.send(serve(batch, cmd, payload))
        if cmd == "close":
            return


class RayBatch:
    """An EnvBatch in a Ray actor (vec_env's ray backend): the same protocol as worker_main."""

    def __init__(self, config, start, stop):
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        try:
            self.batch, self.error = EnvBatch(config, start, stop), None
        except Exception as err:
            self.batch, self.error = None, repr(err)

    def ready(self):
        return ("error", self.error) if self.error else ("ready", None)

    def call(self, cmd, payload):
        return serve(self.batch, cmd, payload)
