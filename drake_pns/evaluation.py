"""One-shot episodes in the training simulator: explore, switch, act (paper, "Uncertainty-Based
Policy Switching" and the one-shot evaluation), and their parallel evaluation.

``one_shot_episode`` is the one definition of an episode used by the uncertainty-threshold
stage (switch forced at a given step) and by ``pns evaluate`` (switch by the rule of
``drake_pns.switching``). Per control step k (t = k / 24 s):

1. while exploring, the ensemble estimator reads the observation; its mixture std (normalised
   units) and the time decide the switch (``Switcher``), which latches the estimate;
2. exploring: the exploration policy's deterministic action; after the switch: the task
   policy's deterministic action from the last 5 observations (kept from the episode start, so
   at the switch it holds real history), the latched estimate and the goal (a recurrent task
   policy, the DR+LSTM baseline's: from the newest observation and the goal, its memory
   starting at the switch);
3. the training environment steps (ManipulationEnv, task rules: a workspace violation during
   exploration already fails the episode).

The task phase lasts at most the task's horizon (300 steps) after the switch; success is the
paper's criterion (``drake_pns.envs.task_rules.episode_success``: in the target at the horizon
counts).
A diverging simulation ends the episode as a failure (``diverged`` set).
"""

import math
import os
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from drake_pns import switching
from drake_pns.envs import task_rules
from drake_pns.learning.networks import ObservationHistory
from drake_pns.parallel import run_parallel
from drake_pns.properties import property_set
from drake_pns.sensitivity import wilson_interval
from drake_pns.tasks import get_task


@dataclass
class EpisodeRecord:
    """One one-shot episode. Physical units: properties as PropertySet (friction -, restitution -,
    mass kg, CoM m); uncertainties are physical std (normalised std x half-range)."""

    success: bool
    failure: bool
    diverged: bool
    switched: bool  # switch_reason is "uncertainty" (not the minimum time, not the cap)
    switch_time_s: float  # exploration time [s]
    true_properties: list
    estimated_properties: list
    uncertainties: list
    estimate_normalised: list
    uncertainty_normalised: list
    final_object_xy: list
    steps: int
    trace: dict = None  # per exploration step: t [s], estimate and std (normalised), if asked
    switch_reason: str | None = None  # drake_pns.switching.REASONS; None: ended while exploring


def _t(x):
    return torch.as_tensor(np.asarray(x, dtype=np.float32))[None]


def _estimate(bundle, obs, state):
    """The ensemble's step on one observation -> (mean (P,), std (P,), new state), normalised."""
    est, state = bundle.estimator.step(_t(obs), state)
    return est.mean[0].numpy().astype(float), est.var[0].sqrt().numpy().astype(float), state


class _TaskFromStart:
    """A switcher already in task mode at t = 0 with `estimate` latched: the true properties
    (privileged evaluation: the task policy alone, no exploration, no estimate), or a first
    estimate the estimator rewrites every step (online: the UP-OSI baseline)."""

    mode = switching.TASK
    reason = None
    switch_time = 0.0

    def __init__(self, estimate):
        self.estimate = np.asarray(estimate, dtype=float)


def one_shot_episode(
    env,
    bundle,
    rng,
    *,
    properties=None,
    switch_step=None,
    record_trace=False,
    task_horizon_steps=None,
    privileged=False,
    online=False,
):
    """Run one episode on `env` (a ManipulationEnv in task mode whose own horizon is at least the
    time cap plus the task horizon, see ``episode_env_config``). switch_step: force the switch
    at that control step (threshold stage); None: the switch rule with the bundle's thresholds
    and time cap. task_horizon_steps: steps of the task phase (default: the task's 300).
    privileged: no exploration; the task policy acts from step 0 on the true properties (the
    record's estimate is the truth, its switch reason None, its exploration time 0).
    online: no exploration; the task policy acts from step 0 on the bundle's estimator's
    estimate of every step (the record's estimate is the last one).
    Returns an EpisodeRecord."""
    pset = property_set(bundle.task)
    dt = env.control_dt
    horizon = task_horizon_steps or env.layout.horizon_steps
    cap_steps = int(round(bundle.time_cap_s / dt))
    obs = env.reset(rng, properties)
    truth = env.properties
    goal = _t(env.target)
    hist = ObservationHistory(1, obs.shape[0])
    stack = hist.reset(_t(obs))
    hidden = bundle.exploration_policy.initial_hidden(1)
    task_policy = bundle.task_policy
    task_hidden = task_policy.initial_hidden(1) if task_policy.recurrent else None
    est_state = bundle.estimator.initial_state(1)
    if privileged and online:
        raise ValueError("one_shot_episode: privileged and online exclude each other")
    if privileged:
        switcher = _TaskFromStart(pset.normalize(truth))
    elif online:
        switcher = _TaskFromStart(np.zeros(pset.dim))
    elif switch_step is None:
        switcher = switching.Switcher(
            bundle.uncertainty_thresholds, bundle.time_cap_s, bundle.min_exploration_time_s
        )
    else:  # forced: thresholds no uncertainty is under, and the cap at the forced step
        switcher = switching.Switcher(np.full(pset.dim, -np.inf), min(switch_step, cap_steps) * dt)
    trace = {"t": [], "estimate": [], "std": []} if record_trace else None
    est_n = std_n = np.zeros(pset.dim)
    result = None
    k = task_steps = 0
    with torch.inference_mode():
        while True:
            if online:
                est_n, std_n, est_state = _estimate(bundle, obs, est_state)
                switcher.estimate = est_n
            if switcher.mode == switching.EXPLORE:
                est_n, std_n, est_state = _estimate(bundle, obs, est_state)
                if trace is not None:
                    trace["t"].append(k * dt)
                    trace["estimate"].append(est_n.tolist())
                    trace["std"].append(std_n.tolist())
                switcher.update(k * dt, est_n, std_n)
            if switcher.mode == switching.EXPLORE:
                action, _, _, hidden = bundle.exploration_policy.act(_t(obs), hidden, deterministic=True)
            elif task_policy.recurrent:
                x = task_policy.inputs(_t(obs), goal)
                action, _, _, task_hidden = task_policy.act(x, task_hidden, deterministic=True)
                task_steps += 1
            else:
                latched = torch.as_tensor(switcher.estimate, dtype=torch.float32)[None]
                action, _ = task_policy.act(stack, latched, goal, deterministic=True)
                task_steps += 1
            result = env.step(action[0].numpy())
            k += 1
            obs = result.obs
            stack = hist.push(_t(obs), torch.zeros(1, dtype=torch.bool))
            if result.terminated or result.truncated or result.diverged:
                break
            if task_steps >= horizon:
                break
    pose = env.sim.object_pose() if not result.diverged else (math.nan, math.nan, math.nan)
    cut_off = not result.terminated and not result.diverged and (task_steps >= horizon or result.truncated)
    success = task_rules.episode_success(
        bundle.task, env.target, pose[:2], succeeded=result.success, cut_off=cut_off
    )
    latched = switcher.estimate if switcher.estimate is not None else est_n
    half = 0.5 * (np.asarray(pset.high) - np.asarray(pset.low))
    return EpisodeRecord(
        success=success,
        failure=bool(result.failure),
        diverged=bool(result.diverged),
        switched=switcher.reason == switching.BY_UNCERTAINTY,
        switch_time_s=float(switcher.switch_time if switcher.switch_time is not None else k * dt),
        true_properties=np.asarray(truth, dtype=float).tolist(),
        estimated_properties=pset.denormalize(np.clip(latched, -1.0, 1.0)).tolist(),
        uncertainties=(std_n * half).tolist(),
        estimate_normalised=np.asarray(latched, dtype=float).tolist(),
        uncertainty_normalised=std_n.tolist(),
        final_object_xy=[float(pose[0]), float(pose[1])],
        steps=k,
        trace=trace,
        switch_reason=switcher.reason,
    )


# -- parallel evaluation -----------------------------------------------------------------------
_WORKER = {}


def episode_env_config(task, time_cap_s, task_horizon_steps, physics=None):
    """The training environment of one-shot episodes: noise as in training, nominal start, a
    horizon covering the longest exploration plus the task phase, and `physics` (a
    PhysicsConfig: the bundle's; None = the default planar scene)."""
    from drake_pns.config import EnvConfig, PhysicsConfig

    cap_steps = get_task(task).control_steps(time_cap_s)
    env = EnvConfig(task=task, horizon_steps=cap_steps + task_horizon_steps + 1)
    return (physics or PhysicsConfig()).apply(env)


def _init_worker(bundle, env_config, task_horizon_steps, fidelity="training", privileged=False, online=False):
    from drake_pns.envs.drake_env import ManipulationEnv

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    env = ManipulationEnv(env_config, fidelity=fidelity)
    _WORKER.update(bundle=bundle, env=env, horizon=task_horizon_steps, privileged=privileged, online=online)


def _run_one(job):
    seed, index, switch_step, record_trace = job
    rng = np.random.default_rng([seed, index])
    return one_shot_episode(
        _WORKER["env"],
        _WORKER["bundle"],
        rng,
        switch_step=switch_step,
        record_trace=record_trace,
        task_horizon_steps=_WORKER["horizon"],
        privileged=_WORKER["privileged"],
        online=_WORKER["online"],
    )


def run_episodes(
    bundle,
    *,
    episodes,
    seed,
    switch_steps=None,
    workers=0,
    record_trace=False,
    progress=None,
    task_horizon_steps=0,
    fidelity="training",
    privileged=False,
    backend=None,
    online=False,
):
    """`episodes` one-shot episodes (episode i draws everything from default_rng([seed, i]), so
    results do not depend on the worker count, and the same seed gives the same objects in
    either world). switch_steps: per-episode forced switch step or None; task_horizon_steps: 0 =
    the task's 300; fidelity: "training" (the bundle's training physics) or "hifi" (the
    hydroelastic free-object scene at 2 ms with the same pusher and command path: the physics
    gap without the arm); privileged: the task policy alone on the true properties
    (one_shot_episode); online: the task policy from step 0 on the estimator's every-step
    estimate (one_shot_episode); backend: where the episodes run (drake_pns.parallel). Returns
    a list of EpisodeRecord in episode order."""
    horizon = task_horizon_steps or get_task(bundle.task).layout.horizon_steps
    env_config = episode_env_config(bundle.task, bundle.time_cap_s, horizon, bundle.physics)
    jobs = [
        (seed, i, None if switch_steps is None else int(switch_steps[i]), record_trace)
        for i in range(episodes)
    ]
    return run_parallel(
        _run_one,
        jobs,
        initializer=_init_worker,
        initargs=(bundle, env_config, horizon, fidelity, privileged, online),
        backend=backend,
        workers=workers,
        progress=progress,
        chunksize=4,
    )


def summarize(records, task, sim="training", wall_s=None, *, error_thresholds=None, min_time_s=0.0):
    """The `pns evaluate --json` summary (keys are a public interface, README).

    error_thresholds (P,): the bundle's task-informed error thresholds
    (PolicyBundle.error_thresholds, from sensitivity.json) in NORMALISED units (absolute error in
    PropertySet.normalize's [-1, 1] space), +inf for a saturated property; None: the
    exploration success rate is NaN. min_time_s [s]: the bundle's minimum exploration time (> 0: switch_decided_by counts
    "min_time"). Keys added to the basic ones:

    - switched_rate: the fraction of episodes whose switch the uncertainty decided
      (switch_reason "uncertainty", drake_pns.switching), not the floor, not the cap;
    - switch_decided_by: episodes per switch reason ("uncertainty", "time_cap", and "min_time"
      when the bundle has a floor); an episode that ended while exploring is in none;
    - exploration_success_rate: the fraction of episodes whose every property's absolute
      estimation error at the switch, |normalize(estimate) - normalize(true)|, is strictly below
      its error threshold (a saturated property, threshold +inf, always counts as met; an episode
      that ended while exploring is judged on its last estimate);
    - exploration_time_s_p10 / _p50 / _p90 beside _mean [s];
    - per_property_bias: mean of (estimate - truth) at the switch, physical units, beside
      per_property_rmse (an estimator that reads one world's objects systematically high or low);
    - exploration_time_s_by_property: per property, 5 equal bins of its sampling range
      (PropertySet low..high, by the true value): bin_edges (6, physical units), mean_s (5; None
      for an empty bin) and count (5).
    """
    pset = property_set(task)
    n = len(records)
    succ = np.array([r.success for r in records])
    times = np.array([r.switch_time_s for r in records])
    err = np.array([np.subtract(r.estimated_properties, r.true_properties) for r in records]).reshape(
        n, pset.dim
    )
    lo, hi = wilson_interval(int(succ.sum()), n)
    out = {
        "success_rate": float(succ.mean()) if n else math.nan,
        "success_rate_ci95": [float(lo), float(hi)],
        "exploration_time_s_mean": float(times.mean()) if n else math.nan,
        "exploration_time_s_p10": _percentile(times, 10),
        "exploration_time_s_p50": _percentile(times, 50),
        "exploration_time_s_p90": _percentile(times, 90),
        "switched_rate": float(np.mean([r.switched for r in records])) if n else math.nan,
        "switch_decided_by": switch_decided_by(records, min_time_s),
        "exploration_success_rate": exploration_success_rate(records, task, error_thresholds),
        "exploration_time_s_by_property": exploration_time_by_property(records, task),
        "per_property_rmse": {
            name: float(np.sqrt(np.mean(err[:, j] ** 2))) for j, name in enumerate(pset.names)
        },
        "per_property_bias": {name: float(np.mean(err[:, j])) for j, name in enumerate(pset.names)},
        "per_property_units": {s.name: s.unit for s in pset.specs},
        "failure_rate": float(np.mean([r.failure for r in records])) if n else math.nan,
        "diverged": int(sum(r.diverged for r in records)),
        "episodes": n,
        "sim": sim,
        "task": task,
    }
    if wall_s is not None:
        out["wall_s"] = round(float(wall_s), 1)
    return out


def _percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else math.nan


def switch_decided_by(records, min_time_s=0.0):
    """{reason: episodes} over "uncertainty", "time_cap" and, when min_time_s > 0 or a record
    reports it, "min_time" (drake_pns.switching); episodes that never switched are in none."""
    reasons = [r.switch_reason for r in records]
    keys = [switching.BY_UNCERTAINTY, switching.BY_TIME_CAP]
    if min_time_s > 0 or switching.BY_MIN_TIME in reasons:
        keys.append(switching.BY_MIN_TIME)
    return {k: reasons.count(k) for k in keys}


def exploration_success_rate(records, task, error_thresholds):
    """Fraction of records whose every |normalised estimate - normalised truth| is strictly
    below error_thresholds (P,) [normalised units; +inf: always met]; NaN without thresholds
    or records."""
    if error_thresholds is None or not records:
        return math.nan
    pset = property_set(task)
    th = np.asarray(error_thresholds, dtype=float)
    est = pset.normalize(np.array([r.estimated_properties for r in records], dtype=float))
    true = pset.normalize(np.array([r.true_properties for r in records], dtype=float))
    return float(np.mean(np.all((np.abs(est - true) < th) | np.isposinf(th), axis=-1)))


def exploration_time_by_property(records, task, bins=5):
    """{name: {bin_edges, mean_s, count}}: exploration time [s] over `bins` equal bins of each
    property's sampling range by its true value (the top edge falls into the last bin)."""
    pset = property_set(task)
    times = np.array([r.switch_time_s for r in records], dtype=float)
    true = np.array([r.true_properties for r in records], dtype=float).reshape(len(records), pset.dim)
    out = {}
    for j, name in enumerate(pset.names):
        edges = np.linspace(pset.low[j], pset.high[j], bins + 1)
        idx = np.clip(np.searchsorted(edges, true[:, j], side="right") - 1, 0, bins - 1)
        count = np.bincount(idx, minlength=bins)
        sums = np.bincount(idx, weights=times, minlength=bins)
        out[name] = {
            "bin_edges": edges.tolist(),
            "mean_s": [float(s / c) if c else None for s, c in zip(sums, count)],
            "count": count.tolist(),
        }
    return out


def evaluate_one_shot(
    bundle,
    *,
    episodes,
    seed,
    workers=0,
    progress=None,
    task_horizon_steps=0,
    fidelity="training",
    privileged=False,
    backend=None,
):
    """Rule-switched one-shot episodes in the training simulator (or, fidelity "hifi", the
    hydroelastic scene with the same pusher: see run_episodes) -> (summary dict, records); the
    summary's "sim" is the fidelity, its "privileged" the flag."""
    t0 = time.perf_counter()
    records = run_episodes(
        bundle,
        episodes=episodes,
        seed=seed,
        workers=workers,
        progress=progress,
        task_horizon_steps=task_horizon_steps,
        fidelity=fidelity,
        privileged=privileged,
        backend=backend,
    )
    summary = summarize_bundle(records, bundle, fidelity, time.perf_counter() - t0)
    summary["privileged"] = bool(privileged)
    return summary, records


def summarize_bundle(records, bundle, sim, wall_s):
    """`summarize` with the bundle's task, its task-informed error thresholds (exploration
    success) and its switch floor: the summary of both evaluation worlds."""
    return summarize(
        records,
        bundle.task,
        sim,
        wall_s,
        error_thresholds=bundle.error_thresholds,
        min_time_s=bundle.min_exploration_time_s,
    )


def records_to_jsonable(records):
    return [asdict(r) for r in records]
