"""Vectorised training environments in the shape rsl_rl's VecEnv expects.

The Drake simulators run in worker processes (one per core by default), each stepping a batch
of small diagrams with numpy and no torch; this learner-side class turns the batches into torch
tensors of shape (num_envs, ...). One message per worker per step (never per environment).

Contract:
- ``reset() -> (obs, extras)``; ``step(actions) -> (obs, rewards, dones, extras)`` with
  ``obs`` (num_envs, obs_dim) float32, ``rewards`` (num_envs,), ``dones`` (num_envs,) bool, and
  ``extras`` holding ``time_outs``, ``success``, ``failure``, ``diverged`` (num_envs,) and the
  privileged ``properties`` (num_envs, n_props) and ``goal`` (num_envs, 2) of the episodes that
  the returned ``obs`` belong to; ``stepped_properties`` are those of the episodes that took
  the step (they differ where an episode ended and was reset).
- Finished episodes reset automatically; ``obs`` is then the new episode's first observation.
- ``reward_hook(obs, rewards, dones, extras) -> rewards``: set by the learner (e.g. the
  estimator's exploration reward); called in the learner process after every step.
- Deterministic for a given seed, whatever the worker count (one Generator per environment).
- ``rollout(policy, steps)`` runs a numpy policy inside the workers for a whole chunk (no
  per-step barrier); the throughput benchmark uses it with the scripted policy.
- A worker process that dies (killed, out of memory, a crash in Drake) is restarted with its
  environments (at most MAX_WORKER_RESTARTS times): their episodes end as time-outs (the value
  bootstrapped, neither success nor failure) and start afresh from the seed's generators;
  ``worker_restarts`` counts them and a warning says so. An exception inside a worker is not a
  death: it stops the run with its message (WorkerError).
"""

import logging
import multiprocessing as mp
import os

import numpy as np
import torch

from drake_pns.config import VecEnvConfig, check_plant_copies, plant_copies
from drake_pns.envs.worker import EnvBatch, RayBatch, worker_main
from drake_pns.parallel import connect_ray, current_backend, import_ray, ray_cpus

log = logging.getLogger(__name__)

MAX_WORKER_RESTARTS = 10
"""Worker deaths a VecEnv survives; the next one is a WorkerError."""


class WorkerError(RuntimeError):
    pass


class _WorkerDied(Exception):
    pass


def _split(num_envs, num_workers, group_size=1):
    """Contiguous ranges of environments per worker, cut on multiples of group_size."""
    groups = -(-num_envs // group_size)
    bounds = (np.linspace(0, groups, num_workers + 1).round().astype(int) * group_size).clip(max=num_envs)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


class _PipeWorker:
    """A spawned worker process serving EnvBatch requests over a pipe (worker_main)."""

    def __init__(self, config, start, stop):
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=worker_main, args=(child, config, start, stop), daemon=True)
        self.proc.start()
        self._dead = False

    @property
    def pid(self):
        return self.proc.pid

    def kill(self):
        self.proc.kill()
        self.proc.join(timeout=5)

    def send(self, cmd, payload):
        try:
            self.conn.send((cmd, payload))
        except (BrokenPipeError, ConnectionResetError, OSError):
            self._dead = True

    def recv(self):
        if self._dead:
            raise _WorkerDied()
        try:
            return self.conn.recv()
        except (EOFError, ConnectionResetError, OSError):
            raise _WorkerDied() from None

    def close(self):
        if not self._dead:
            try:
                self.conn.send(("close", None))
                self.conn.recv()
            except (OSError, EOFError):
                pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()


class _RayWorker:
    """A Ray actor holding the EnvBatch (worker.RayBatch), one CPU."""

    def __init__(self, actor_cls, config, start, stop):
        self.actor = actor_cls.remote(config, start, stop)
        self._ref = self.actor.ready.remote()

    @property
    def pid(self):
        return id(self.actor)

    def kill(self):
        import ray

        ray.kill(self.actor, no_restart=True)

    def send(self, cmd, payload):
        self._ref = self.actor.call.remote(cmd, payload)

    def recv(self):
        import ray

        try:
            return ray.get(self._ref)
        except ray.exceptions.RayActorError:
            raise _WorkerDied() from None

    def close(self):
        import ray

        try:
            ray.kill(self.actor, no_restart=True)
        except Exception:  # already gone
            pass


class VecEnv:
    def __init__(
        self, config: VecEnvConfig = VecEnvConfig(), *, processes=True, reward_hook=None, backend=None
    ):
        """`processes`: False steps every batch in this process (tests, tutorials); `backend`
        (drake_pns.parallel.Backend; None = parallel.current_backend()): the workers are local
        processes or Ray actors."""
        check_plant_copies(config)
        self.config = config
        self.num_envs = config.num_envs
        self.reward_hook = reward_hook
        self.backend = backend or current_backend()
        self._ray_started = False
        if processes and self.backend.kind == "ray":
            ray = import_ray()
            self._ray_started = connect_ray(ray, self.backend.address)
            self._actor_cls = ray.remote(num_cpus=1)(RayBatch)
            workers = config.num_workers or ray_cpus(ray)
        else:
            workers = config.num_workers or os.cpu_count() or 1
        self.ranges = _split(config.num_envs, min(workers, config.num_envs), plant_copies(config))
        self.device = torch.device("cpu")
        self._local = None
        self._workers = []
        self.worker_restarts = 0
        if processes:
            self._workers = [self._make_worker(a, b) for a, b in self.ranges]
            for w in self._workers:
                self._expect(w, "ready")
        else:
            self._local = [EnvBatch(config, a, b) for a, b in self.ranges]
        dims = {"cartpole": (4, 1)}
        self.num_obs, self.num_actions = dims.get(config.env.task, (5, 2))
        self.max_episode_length = config.env.horizon_steps or 300
        self._obs = None
        self.extras = {}

    def _make_worker(self, start, stop):
        if self.backend.kind == "ray":
            return _RayWorker(self._actor_cls, self.config, start, stop)
        return _PipeWorker(self.config, start, stop)

    def _expect(self, worker, tag="ok", *, died_ok=False):
        try:
            status, payload = worker.recv()
        except _WorkerDied:
            if died_ok:
                raise
            status, payload = "error", "the worker process died (see its traceback above)"
        if status == "error" or status != tag:
            self.close()
            raise WorkerError(f"environment worker failed: {payload}")
        return payload

    def _broadcast(self, cmd, payloads):
        if self._local is not None:
            return [getattr(b, cmd)(*([] if p is None else [p])) for b, p in zip(self._local, payloads)]
        for w, p in zip(self._workers, payloads):
            w.send(cmd, p)
        results, dead = [], []
        for i, w in enumerate(self._workers):
            try:
                results.append(self._expect(w, died_ok=True))
            except _WorkerDied:
                results.append(None)
                dead.append(i)
        for i in dead:
            results[i] = self._restart(i, cmd, payloads[i])
        return results

    def _restart(self, i, cmd, payload):
        """Replace dead worker i; its environments start afresh. The reply stands in for the
        lost one: a reset's, a step whose episodes all ended as time-outs, or the rollout rerun."""
        if self.worker_restarts >= MAX_WORKER_RESTARTS:
            self.close()
            raise WorkerError(f"environment workers died {self.worker_restarts + 1} times; giving up")
        self.worker_restarts += 1
        start, stop = self.ranges[i]
        log.warning(
            "environment worker %d (environments %d-%d) died; restarted (%d restarts so far), its "
            "episodes end as time-outs",
            i,
            start,
            stop - 1,
            self.worker_restarts,
        )
        self._workers[i].close()
        self._workers[i] = w = self._make_worker(start, stop)
        self._expect(w, "ready")
        w.send("reset", None)
        obs, priv = self._expect(w)
        if cmd == "reset":
            return obs, priv
        if cmd == "rollout":
            w.send(cmd, payload)
            return self._expect(w)
        if cmd not in ("step", "step_some"):
            raise WorkerError(f"environment worker {i} died during {cmd!r}")
        n = stop - start
        out = {"reward": np.zeros(n), "episode_length": np.zeros(n, dtype=np.int64)}
        out.update({k: np.zeros(n, dtype=bool) for k in ("success", "failure", "diverged")})
        out.update({k: np.ones(n, dtype=bool) for k in ("done", "time_out")})
        out["stepped_properties"], out["stepped_goal"] = priv["properties"], priv["goal"]
        out.update(priv)
        return obs, out

    def reset(self):
        results = self._broadcast("reset", [None] * len(self.ranges))
        obs = np.concatenate([r[0] for r in results])
        priv = {k: np.concatenate([r[1][k] for r in results]) for k in results[0][1]}
        self._obs = torch.as_tensor(obs, dtype=torch.float32)
        self.extras = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in priv.items()}
        return self._obs, self.extras

    def get_observations(self):
        if self._obs is None:
            self.reset()
        return self._obs, self.extras

    def step(self, actions, active=None):
        """One control step of all environments. `active` (num_envs,) bool, optional: the
        environments whose results are still needed (an evaluation whose environments have run
        their episodes); the others may be left unstepped (EnvBatch.step), which saves their
        simulation and changes no active environment's result."""
        a = actions.detach().cpu().numpy() if isinstance(actions, torch.Tensor) else np.asarray(actions)
        if a.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.num_actions}), got {a.shape}")
        if active is None:
            results = self._broadcast("step", [a[s:e] for s, e in self.ranges])
        else:
            m = active.cpu().numpy() if isinstance(active, torch.Tensor) else np.asarray(active)
            if m.shape != (self.num_envs,):
                raise ValueError(f"active must have shape ({self.num_envs},), got {m.shape}")
            results = self._broadcast("step_some", [(a[s:e], m[s:e].astype(bool)) for s, e in self.ranges])
        obs = np.concatenate([r[0] for r in results])
        info = {k: np.concatenate([r[1][k] for r in results]) for k in results[0][1]}
        self._obs = torch.as_tensor(obs, dtype=torch.float32)
        rewards = torch.as_tensor(info.pop("reward"), dtype=torch.float32)
        dones = torch.as_tensor(info.pop("done"))
        self.extras = {
            "time_outs": torch.as_tensor(info.pop("time_out")),
            **{k: torch.as_tensor(v) for k, v in info.items()},
        }
        if self.reward_hook is not None:
            rewards = self.reward_hook(self._obs, rewards, dones, self.extras)
        return self._obs, rewards, dones, self.extras

    def rollout(self, policy, steps):
        """Run `steps` control steps with a picklable numpy `policy` inside the workers (one
        message per worker for the whole chunk instead of one per step; see
        EnvBatch.rollout). Returns numpy arrays of shape (steps, num_envs, ...). The
        environments continue from where step()/rollout() left them."""
        results = self._broadcast("rollout", [(policy, steps)] * len(self.ranges))
        return {k: np.concatenate([r[k] for r in results], axis=1) for k in results[0]}

    def worker_modules(self):
        """sys.modules of the first worker (to check that workers never import torch)."""
        if self._local is not None:
            raise RuntimeError("in-process VecEnv has no workers")
        self._workers[0].send("modules", None)
        return self._expect(self._workers[0])

    def close(self):
        for w in self._workers:
            w.close()
        self._workers = []
        if self._ray_started:
            import ray

            ray.shutdown()
            self._ray_started = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
