"""The paper's CartPole sensitivity analysis (appendix "Sensitivity analysis --- CartPole"),
end to end on one CPU worker: train the privileged CartPole task policy (resumable), check its
held-out success, sweep the estimation error of each property, fit the uni-modal curves and
compute the thresholds. Writes

    <out>/task_policy.pt     the task-policy checkpoint the sweep used (best held-out eval)
    <out>/sensitivity.json   drake_pns.sensitivity.save_sensitivity
    <out>/sensitivity.png    drake_pns.plotting.plot_sensitivity
    <out>/config.yaml        the resolved TaskPolicyConfig
    <out>/report.json        env steps, wall-clock s, held-out success, thresholds, date, machine

`--policy lqr` runs the same checks and sweep on the privileged model-based controller
(drake_pns.envs.cartpole_lqr: a discrete LQR designed from its property input) instead of a
trained network: no training, no checkpoint; <out> (default models/checkpoints/cartpole/lqr)
gets sensitivity.json, sensitivity.png and report.json, the report naming the controller's
weights. Why both: the PPO policy ignores its property inputs (see the report's ablation),
so its sweep is flat whatever the properties do; the LQR shows what they do to a controller
that uses them.

The report also holds an input ablation: held-out success with every property input replaced
at once (mid-range, mirrored); it tells whether the task needs the properties at all.

Training goes to <run-dir>/task_policy (log.jsonl, eval.jsonl, last.pt, best.pt); running the
script again resumes it from last.pt (a larger --total-steps trains on). `pns sensitivity --task
cartpole --checkpoint <run-dir>/task_policy/best.pt` re-runs the sweep alone.

    python analysis/cartpole_sensitivity.py                        # defaults: 1 M steps, ~20 min on 2 cores
    python analysis/cartpole_sensitivity.py --policy lqr                     # ~5 min, no training
    python analysis/cartpole_sensitivity.py --total-steps 20000 --episodes-per-level 2 \\
        --run-dir /tmp/cp --out /tmp/cp/out                        # a one-minute trial
"""

import argparse
import datetime
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

TASK = "cartpole"


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--run-dir", default="runs/cartpole", help="training run folder (task policy in task_policy/)"
    )
    ap.add_argument(
        "--policy",
        choices=("ppo", "lqr"),
        default="ppo",
        help="ppo: train the task policy network; lqr: the model-based privileged controller",
    )
    ap.add_argument(
        "--out",
        default="",
        help="folder for the released artefacts (default models/checkpoints/cartpole[/lqr])",
    )
    ap.add_argument(
        "--total-steps", type=int, default=0, help="task-policy env-step budget (0: the config's)"
    )
    ap.add_argument("--workers", type=int, default=1, help="simulation worker processes")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--eval-episodes", type=int, default=300, help="held-out episodes of the final check")
    ap.add_argument("--eval-seed", type=int, default=4_242_001, help="seed of the final held-out check")
    ap.add_argument(
        "--episodes-per-level", type=int, default=100, help="sensitivity episodes per property and level"
    )
    ap.add_argument("--sensitivity-seed", type=int, default=777)
    ap.add_argument("--skip-training", action="store_true", help="use the run's best.pt as it is")
    ap.add_argument("--no-ablation", action="store_true", help="skip the property-input ablation check")
    ap.add_argument("--note", default="", help="free text stored in report.json (e.g. how the run went)")
    return ap.parse_args(argv)


def train(args, config, task_dir):
    """Train (or resume) into task_dir; returns the checkpoint to use (best.pt, else last.pt)."""
    from drake_pns.training.task_policy import train_task_policy

    if not args.skip_training:
        last = [0.0]

        def progress(done, total, info):
            if time.monotonic() - last[0] > 30.0:  # a line every 30 s
                last[0] = time.monotonic()
                print(
                    f"  {done}/{total} env steps, window success {info['success_rate_window']:.3f}, "
                    f"lr {info['learning_rate']:.2g}, {info['wall_s']:.0f} s",
                    flush=True,
                )

        summary = train_task_policy(
            config, task_dir, resume=True, progress=progress, log=lambda m: print(m, flush=True)
        )
        print(f"trained: {summary}", flush=True)
    for name in ("best.pt", "last.pt"):
        if (task_dir / name).is_file():
            return task_dir / name
    raise SystemExit(f"no checkpoint in {task_dir}; run without --skip-training")


class _ReplacedProperties:
    """The task policy with its property input replaced by fn(props) (an input ablation)."""

    def __init__(self, policy, fn):
        self.policy, self.fn = policy, fn
        self.recurrent = policy.recurrent

    def act(self, obs_stack, props, goal, deterministic=False):
        return self.policy.act(obs_stack, self.fn(props), goal, deterministic=deterministic)


def input_ablation(policy, args):
    """Held-out success (same episodes as the final check) with EVERY property input wrong at
    once: mid-range (all 0) and mirrored (-true, error 2 |true| normalised units). A success
    rate as high as the unperturbed one means the task does not need the properties."""
    import torch

    from drake_pns.training.task_policy import evaluate_task_policy

    cases = {"mid_range": torch.zeros_like, "mirrored": torch.neg}
    return {
        name: evaluate_task_policy(
            _ReplacedProperties(policy, fn),
            TASK,
            episodes=args.eval_episodes,
            seed=args.eval_seed,
            num_envs=50,
            num_workers=args.workers,
        )["success_rate"]
        for name, fn in cases.items()
    }


def _without_note(argv):
    """argv less --note and its text (the note has its own key in the report)."""
    out, skip = [], False
    for a in argv:
        if skip or a.startswith("--note="):
            skip = False
            continue
        skip = a == "--note"
        if not skip:
            out.append(a)
    return out


def training_state(checkpoint):
    from drake_pns.learning.checkpoints import load_checkpoint
    from drake_pns.properties import property_set

    return load_checkpoint(checkpoint, "task_policy", TASK, property_set(TASK).names)["config"]["state"]


def main(argv=None):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from drake_pns.bundle import load_task_policy
    from drake_pns.config import VecEnvConfig, dump_config
    from drake_pns.io import write_json_atomic
    from drake_pns.plotting import plot_sensitivity
    from drake_pns.sensitivity import save_sensitivity
    from drake_pns.training.pipeline import copy_weights_only as copy_weights_only
    from drake_pns.training.sensitivity_stage import DEFAULT_LEVELS, run_sensitivity
    from drake_pns.training.task_policy import cartpole_task_policy_config, evaluate_task_policy

    args = parse_args(argv)
    base = cartpole_task_policy_config()
    config = replace(
        base,
        vec=VecEnvConfig(
            env=base.vec.env, num_envs=base.vec.num_envs, num_workers=args.workers, seed=args.seed
        ),
        **({"total_env_steps": args.total_steps} if args.total_steps else {}),
    )
    if args.policy == "lqr":
        from drake_pns.envs.cartpole_lqr import ACTION_WEIGHT, MAX_FORCE, STATE_WEIGHTS, CartPoleLQR
        from drake_pns.training.sensitivity_stage import ControllerPolicy

        out = Path(args.out or "models/checkpoints/cartpole/lqr")
        checkpoint = None
        policy = ControllerPolicy(CartPoleLQR(), TASK)
        policy_report = {
            "controller": "drake_pns.envs.cartpole_lqr.CartPoleLQR (discrete LQR from the property input)",
            "state_weights": list(STATE_WEIGHTS),
            "action_weight": ACTION_WEIGHT,
            "max_force_n": MAX_FORCE,
        }
    else:
        task_dir, out = Path(args.run_dir) / "task_policy", Path(args.out or "models/checkpoints/cartpole")
        checkpoint = train(args, config, task_dir)
        state = (
            training_state(task_dir / "last.pt")
            if (task_dir / "last.pt").is_file()
            else training_state(checkpoint)
        )
        chosen = training_state(checkpoint)
        policy = load_task_policy(checkpoint, TASK)
        print(
            f"checkpoint {checkpoint} (update {chosen['update']}, {chosen['env_steps']} env steps)",
            flush=True,
        )
        policy_report = {
            "checkpoint": str(checkpoint),
            "train_env_steps": int(state["env_steps"]),
            "train_updates": int(state["update"]),
            "train_wall_s": round(float(state["wall_s"]), 1),
            "chosen_update": int(chosen["update"]),
            "chosen_env_steps": int(chosen["env_steps"]),
            "eval_history": chosen["history"],
        }
    out.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    held_out = evaluate_task_policy(
        policy, TASK, episodes=args.eval_episodes, seed=args.eval_seed, num_envs=50, num_workers=args.workers
    )
    eval_wall = time.perf_counter() - t0
    print(f"held-out success {held_out['success_rate']:.3f} over {held_out['episodes']} episodes", flush=True)

    ablation = None
    if not args.no_ablation:
        ablation = input_ablation(policy, args)
        print(f"held-out success with every property input wrong: {ablation}", flush=True)

    steps = [0]
    t0 = time.perf_counter()
    result = run_sensitivity(
        policy,
        TASK,
        levels=DEFAULT_LEVELS,
        episodes_per_level=args.episodes_per_level,
        seed=args.sensitivity_seed,
        num_envs=64,
        num_workers=args.workers,
        step_counter=steps,
    )
    sens_wall = time.perf_counter() - t0

    if checkpoint is not None:
        copy_weights_only(checkpoint, out / "task_policy.pt")  # as the pipeline ships it: no optimizer state
        dump_config(config, out / "config.yaml")
    save_sensitivity(out / "sensitivity.json", result)
    plot_sensitivity(result, out / "sensitivity.png")
    report = {
        "task": TASK,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": "2-core CPU",
        "command": " ".join([Path(sys.argv[0]).name, *_without_note(sys.argv[1:] if argv is None else argv)]),
        "task_policy": {
            **policy_report,
            "held_out": {**held_out, "wall_s": round(eval_wall, 1), "deterministic": True},
            "held_out_all_properties_replaced": ablation,
        },
        "sensitivity": {
            "levels": list(DEFAULT_LEVELS),
            "episodes_per_level": args.episodes_per_level,
            "env_steps": int(steps[0]),
            "wall_s": round(sens_wall, 1),
            "p": result.p,
            "thresholds": {n: float(v) for n, v in zip(result.names, result.thresholds)},
            "saturated": [ps.name for ps in result.properties if ps.saturated],
            "fits": {ps.name: ps.fit.to_dict() for ps in result.properties},
            "success_rate": {ps.name: ps.data.success_rate.tolist() for ps in result.properties},
        },
        "note": args.note,
        "files": sorted({p.name for p in out.iterdir()} | {"report.json"}),
    }
    write_json_atomic(out / "report.json", report)
    print(
        json.dumps(
            {
                "held_out_success": held_out["success_rate"],
                **{k: report["sensitivity"][k] for k in ("thresholds", "saturated", "env_steps", "wall_s")},
            }
        )
    )
    for name in report["files"]:
        print(f"wrote {out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
