"""Throughput benchmark (`pns bench env`): the vectorised training environment on all cores
against one hydroelastic planar-pusher environment in one process, both driven by the same
scripted poke-and-strike policy at 24 Hz (policy inference excluded from neither: it is a few
numpy operations per batch)."""

import time

import numpy as np

from drake_pns.config import EnvConfig, VecEnvConfig
from drake_pns.envs.scripted import scripted_action


def _vec_config(task, num_envs, num_workers, seed, envs_per_plant, physics=None):
    env = EnvConfig(task=task)
    return VecEnvConfig(
        env=env if physics is None else physics.apply(env),
        num_envs=num_envs,
        num_workers=num_workers,
        seed=seed,
        envs_per_plant=envs_per_plant,
    )


def bench_vec_env(task, num_envs, num_workers, steps, seed=0, chunk=24, envs_per_plant=0, physics=None):
    """The vectorised environment driven by the scripted policy inside the workers, in
    rollout chunks of `chunk` steps (as an on-policy learner collects them)."""
    from drake_pns.envs.scripted import ScriptedPolicy
    from drake_pns.envs.vec_env import VecEnv

    cfg = _vec_config(task, num_envs, num_workers, seed, envs_per_plant, physics)
    policy = ScriptedPolicy(task)
    episodes = successes = 0
    with VecEnv(cfg) as env:
        env.reset()
        start = time.perf_counter()
        for _ in range(steps // chunk):
            traj = env.rollout(policy, chunk)
            episodes += int(traj["done"].sum())
            successes += int(traj["success"].sum())
        elapsed = time.perf_counter() - start
        workers = len(env.ranges)
    return {
        "env_steps_per_s": num_envs * (steps // chunk) * chunk / elapsed,
        "episodes": episodes,
        "successes": successes,
        "num_envs": num_envs,
        "num_workers": workers,
    }


def bench_vec_env_lockstep(task, num_envs, num_workers, steps, seed=0, envs_per_plant=0, physics=None):
    """The same through the per-step VecEnv.step API (one message per worker per step, the
    scripted policy in the learner process)."""
    import torch

    from drake_pns.envs.vec_env import VecEnv

    cfg = _vec_config(task, num_envs, num_workers, seed, envs_per_plant, physics)
    with VecEnv(cfg) as env:
        obs, extras = env.reset()
        t = np.zeros(num_envs)
        start = time.perf_counter()
        for _ in range(steps):
            a = scripted_action(task, obs.numpy().astype(float), extras["goal"].numpy(), t)
            obs, _, dones, extras = env.step(torch.as_tensor(a))
            t += 1.0 / 24.0
            t[dones.numpy()] = 0.0
        elapsed = time.perf_counter() - start
    return {"env_steps_per_s": num_envs * steps / elapsed}


def bench_single(task, fidelity, steps, seed=0):
    from drake_pns.envs.drake_env import ManipulationEnv

    env = ManipulationEnv(EnvConfig(task=task), fidelity=fidelity)
    rng = np.random.default_rng(seed)
    obs = env.reset(rng)
    t = 0.0
    episodes = 0
    start = time.perf_counter()
    for _ in range(steps):
        a = scripted_action(task, obs[None], env.target[None], np.array([t]))[0]
        r = env.step(a)
        t += 1.0 / 24.0
        obs = r.obs
        if r.terminated or r.truncated:
            episodes += 1
            obs = env.reset(rng)
            t = 0.0
    elapsed = time.perf_counter() - start
    return {"env_steps_per_s": steps / elapsed, "episodes": episodes, "time_step_s": env.sim.time_step}


PROFILED = {
    "drake_advance": ("sim.py", "advance"),
    "arm_response": ("arm_response.py", "step"),
    "reset": ("drake_env.py", "reset"),
    "policy": ("scripted.py", "scripted_action"),
}
"""Profile rows: (file name, function name) whose cumulative time each row reports."""


def profile_env_step(task, physics, steps=480, seed=0):
    """Where one training environment's control step spends its time, in this process under
    cProfile: the share of the wall-clock in Drake's AdvanceTo (SceneGroup.advance), the arm
    response filter, resets, the scripted policy standing in for inference, and the rest of the
    environment's Python (observation, reward, termination). cProfile slows Python more than
    Drake's C++, so the Python shares are upper bounds. Also the plain (unprofiled) env steps/s
    of this one environment."""
    import cProfile
    import pstats

    from drake_pns.envs.drake_env import ManipulationEnv

    env = ManipulationEnv(physics.apply(EnvConfig(task=task)))

    def run(n):
        rng = np.random.default_rng(seed)
        obs, t = env.reset(rng), 0.0
        for _ in range(n):
            a = scripted_action(task, obs[None], env.target[None], np.array([t]))[0]
            r = env.step(a)
            obs, t = r.obs, t + 1.0 / 24.0
            if r.terminated or r.truncated:
                obs, t = env.reset(rng), 0.0

    start = time.perf_counter()
    run(steps)
    plain = steps / (time.perf_counter() - start)
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.runcall(run, steps)
    wall = time.perf_counter() - start
    stats = pstats.Stats(profiler).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, callers)
    shares = {}
    for row, (file_name, func) in PROFILED.items():
        shares[row] = (
            sum(v[3] for (f, _, n), v in stats.items() if f.endswith(file_name) and n == func) / wall
        )
    step_total = (
        sum(v[3] for (f, _, n), v in stats.items() if f.endswith("drake_env.py") and n == "step") / wall
    )
    shares["env_python"] = max(0.0, step_total - shares["drake_advance"] - shares["arm_response"])
    shares["other"] = max(0.0, 1.0 - sum(shares.values()))
    return {
        "one_env_steps_per_s": plain,
        "shares": {k: round(v, 3) for k, v in shares.items()},
        "profiled_steps": steps,
    }


def bench_env(
    task="striking",
    num_envs=128,
    num_workers=0,
    steps=288,
    baseline_steps=240,
    envs_per_plant=0,
    physics=None,
    profile=False,
):
    """`physics`: the training scene's PhysicsConfig; None = the task's pipeline preset (the
    physics the shipped pipeline trains in). profile: add "profile" (profile_env_step) and
    "worker_efficiency", the vectorised env steps/s over num_workers x one environment's."""
    from drake_pns.config import plant_copies
    from drake_pns.training.pipeline import PipelineConfig

    if physics is None:
        physics = PipelineConfig.for_task(task).physics
    vec = bench_vec_env(task, num_envs, num_workers, steps, envs_per_plant=envs_per_plant, physics=physics)
    lockstep = bench_vec_env_lockstep(
        task, num_envs, num_workers, steps // 2, envs_per_plant=envs_per_plant, physics=physics
    )
    base = bench_single(task, "hifi", baseline_steps)
    result = {
        "task": task,
        "env_steps_per_s": vec["env_steps_per_s"],
        "lockstep_env_steps_per_s": lockstep["env_steps_per_s"],
        "baseline_env_steps_per_s": base["env_steps_per_s"],
        "ratio": vec["env_steps_per_s"] / base["env_steps_per_s"],
        "num_envs": vec["num_envs"],
        "envs_per_plant": plant_copies(_vec_config(task, 1, 1, 0, envs_per_plant, physics)),
        "physics": physics.to_dict(),
        "num_workers": vec["num_workers"],
        "episodes": vec["episodes"],
        "successes_scripted": vec["successes"],
        "baseline_time_step_s": base["time_step_s"],
    }
    if profile:
        result["profile"] = profile_env_step(task, physics)
        one = result["profile"]["one_env_steps_per_s"]
        result["worker_efficiency"] = vec["env_steps_per_s"] / (vec["num_workers"] * one)
    return result
