import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest


def _write_untrained_folder(folder, task, time_cap_s):
    """A checkpoint folder (drake_pns.bundle layout) holding untrained networks: what
    load_bundle reads, in a second instead of the pipeline's ~40 s."""
    from drake_pns.bundle import FILES, save_bundle_manifest, untrained_bundle, weights_id
    from drake_pns.learning.checkpoints import save_checkpoint
    from drake_pns.properties import property_set
    from drake_pns.sensitivity import SensitivityData, save_sensitivity, sensitivity_thresholds
    from drake_pns.uncertainty import UncertaintyThresholds, save_thresholds

    b = untrained_bundle(task, seed=0, time_cap_s=time_cap_s)
    names = list(property_set(task).names)
    common = {"task": task, "property_names": names}
    save_checkpoint(
        folder / FILES["task_policy"],
        kind="task_policy",
        config={"policy": b.task_policy.hparams},
        state_dict={"policy": b.task_policy.state_dict()},
        **common,
    )
    save_checkpoint(
        folder / FILES["exploration_policy"],
        kind="exploration_policy",
        config={"policy": b.exploration_policy.hparams},
        state_dict={"policy": b.exploration_policy.state_dict()},
        **common,
    )
    save_checkpoint(
        folder / FILES["estimator"],
        kind="estimator",
        config={"estimator": b.estimator.hparams},
        state_dict={"estimator": b.estimator.state_dict()},
        **common,
    )
    levels = np.linspace(0.0, 1.0, 5)
    data = [SensitivityData(n, levels, np.array([9, 8, 6, 4, 2]), np.full(5, 10)) for n in names]
    save_sensitivity(folder / FILES["sensitivity"], sensitivity_thresholds(data))
    est_id = weights_id(b.estimator)
    save_thresholds(
        folder / FILES["uncertainty_thresholds"],
        UncertaintyThresholds(tuple(names), b.uncertainty_thresholds, 0.5, est_id, 1, 2),
    )
    save_bundle_manifest(folder, task, time_cap_s)
    return folder


@pytest.fixture(scope="session")
def deploy_folders(tmp_path_factory):
    """{task: a loadable checkpoint folder of untrained networks, exploration capped at 0.5 s}
    for commands that need checkpoints (built once per session)."""
    root = tmp_path_factory.mktemp("deploy")
    out = {}
    for task in ("striking", "edge_pushing"):
        (root / task).mkdir()
        out[task] = _write_untrained_folder(root / task, task, time_cap_s=0.5)
    return out


@pytest.fixture
def half_succeed(monkeypatch):
    """Untrained policies never succeed in 24 steps; for the plumbing of the threshold stage,
    mark every other one-shot episode successful (the real outcome is tested elsewhere)."""
    import drake_pns.evaluation as ev

    real = ev.one_shot_episode
    count = {"n": 0}

    def fake(*args, **kwargs):
        rec = real(*args, **kwargs)
        count["n"] += 1
        rec.success = count["n"] % 2 == 0
        return rec

    monkeypatch.setattr(ev, "one_shot_episode", fake)
    return count
