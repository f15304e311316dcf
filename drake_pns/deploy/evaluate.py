"""One-shot evaluation in the deployed iiwa diagram (``pns evaluate --sim iiwa``, ``pns sim2sim``).

The same episodes as the training-simulator evaluation (``drake_pns.evaluation``): episode i
draws its properties with ``property_set(task).sample(numpy.random.default_rng([seed, i]))``,
so ``--sim training`` and ``--sim iiwa`` with one seed see the same objects, pair by pair, and
the results do not depend on the worker count. The observation-noise seed of episode i is the
next draw of that generator (``episode_draw``).

Each worker process builds one ``DeployedDiagram`` (a few seconds) and resets it per episode;
``run_episode``'s dict becomes an ``evaluation.EpisodeRecord`` (``DeployedEpisodeRecord`` adds
the timing fields), and the summary is ``evaluation.summarize`` with sim "iiwa" plus
``realtime_factor_mean``.
"""

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from drake_pns.evaluation import EpisodeRecord, summarize_bundle
from drake_pns.parallel import LOCAL, run_parallel
from drake_pns.properties import property_set

DEFAULT_MAX_TIME_S = None
"""Cap on each episode's simulated time [s] when the caller gives none (None: no cap; the
episode ends on its outcome or at the task horizon after the switch). Tests lower it."""


@dataclass
class DeployedEpisodeRecord(EpisodeRecord):
    """An EpisodeRecord from the deployed diagram, with how it ended and how fast it ran."""

    sim_time_s: float = 0.0  # simulated time of the episode [s]
    wall_s: float = 0.0  # wall-clock time of the episode [s]
    realtime_factor: float = math.nan  # sim_time_s / wall_s
    terminated_by: str = ""  # "outcome", "horizon", "max_time" or "diverged"
    noise_seed: int = 0
    arm: dict = None  # diagram.arm_record: worst data-sheet ratios and clamp counts of the arm


def episode_draw(task, seed, index):
    """(properties (P,) physical, observation-noise seed) of episode `index` of `seed`."""
    rng = np.random.default_rng([seed, index])
    props = property_set(task).sample(rng)
    return props, int(rng.integers(2**32))


def record_from_result(task, result, noise_seed=0):
    """run_episode's dict -> DeployedEpisodeRecord (lists in the property order)."""
    pset = property_set(task)
    names = pset.names
    half = 0.5 * (pset.high - pset.low)
    est = np.array([result["estimated_properties"][n] for n in names])
    unc = np.array([result["uncertainties"][n] for n in names])
    xy = result["final_object_xy"]
    switch_time = result["switch_time_s"]
    return DeployedEpisodeRecord(
        success=bool(result["success"]),
        failure=bool(result["failure"]),
        diverged=bool(result["diverged"]),
        switched=bool(result["switched"]),
        # never switched (a failure or the time limit during exploration): all of it explored
        switch_time_s=float(result["sim_time_s"] if switch_time is None else switch_time),
        true_properties=[float(result["true_properties"][n]) for n in names],
        estimated_properties=est.tolist(),
        uncertainties=unc.tolist(),
        estimate_normalised=pset.normalize(est).tolist(),
        uncertainty_normalised=(unc / half).tolist(),
        final_object_xy=[math.nan, math.nan] if xy is None else [float(v) for v in xy],
        steps=int(result["steps"]),
        sim_time_s=float(result["sim_time_s"]),
        wall_s=float(result["wall_s"]),
        realtime_factor=float(result["realtime_factor"]),
        terminated_by=str(result["terminated_by"]),
        switch_reason=result["switch_reason"],
        noise_seed=int(noise_seed),
        arm=result.get("arm"),
    )


# -- workers -----------------------------------------------------------------------------------
_WORKER = {}


def _init_worker(bundle, max_time_s):
    import torch

    from drake_pns.deploy.diagram import BuildDeployedDiagram

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    _WORKER.update(deployed=BuildDeployedDiagram(bundle.task, bundle), max_time_s=max_time_s)


def _run_one(job):
    from drake_pns.deploy.diagram import run_episode

    seed, index = job
    deployed = _WORKER["deployed"]
    props, noise_seed = episode_draw(deployed.task, seed, index)
    result = run_episode(deployed, props, noise_seed, max_time_s=_WORKER["max_time_s"])
    return record_from_result(deployed.task, result, noise_seed)


def run_deployed_episodes(
    bundle, *, episodes, seed, workers=0, progress=None, max_time_s=None, backend=LOCAL
):
    """`episodes` one-shot episodes in the deployed diagram -> DeployedEpisodeRecords in
    episode order. workers: processes (0 = one per core; 1 = in this process);
    progress(done, total) after each episode; backend: drake_pns.parallel."""
    max_time_s = DEFAULT_MAX_TIME_S if max_time_s is None else max_time_s
    jobs = [(seed, i) for i in range(episodes)]
    # one episode is seconds: no chunking
    return run_parallel(
        _run_one,
        jobs,
        initializer=_init_worker,
        initargs=(bundle, max_time_s),
        workers=workers,
        backend=backend,
        progress=progress,
    )


def evaluate_deployed(bundle, *, episodes, seed, workers=0, progress=None, max_time_s=None, backend=LOCAL):
    """Rule-switched one-shot episodes in the deployed iiwa diagram -> (summary, records): the
    ``pns evaluate --json`` keys with sim "iiwa", plus ``realtime_factor_mean`` (mean over the
    episodes of simulated / wall time), ``sim_time_s_mean`` [s] and arm_summary's keys."""
    t0 = time.perf_counter()
    records = run_deployed_episodes(
        bundle,
        episodes=episodes,
        seed=seed,
        workers=workers,
        progress=progress,
        max_time_s=max_time_s,
        backend=backend,
    )
    summary = summarize_bundle(records, bundle, "iiwa", time.perf_counter() - t0)
    finite = [r.realtime_factor for r in records if math.isfinite(r.realtime_factor)]
    summary["realtime_factor_mean"] = float(np.mean(finite)) if finite else math.nan
    summary["sim_time_s_mean"] = float(np.mean([r.sim_time_s for r in records])) if records else math.nan
    summary.update(arm_summary(records))
    return summary, records


def arm_summary(records):
    """Worst case over the episodes of the arm's data-sheet ratios (``iiwa_joint_speed_max_ratio``,
    ``iiwa_joint_position_max_ratio``, ``iiwa_joint_effort_max_ratio``: above 1 is a limit
    exceeded) and ``iiwa_clamps``: per clamp, the total count and the episodes it acted in."""
    arms = [r.arm for r in records if r.arm]
    out = {
        f"iiwa_{key}": max((a[key] for a in arms), default=math.nan)
        for key in ("joint_speed_max_ratio", "joint_position_max_ratio", "joint_effort_max_ratio")
    }
    names = sorted({k for a in arms for k in a["clamps"]} | {"effort_saturated_samples"})
    out["iiwa_clamps"] = {
        name: {
            "total": int(sum(a["clamps"].get(name, a.get(name, 0)) for a in arms)),
            "episodes": int(sum(bool(a["clamps"].get(name, a.get(name, 0))) for a in arms)),
        }
        for name in names
    }
    return out
