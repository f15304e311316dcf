"""The `pns` command line: a thin layer over the library."""

import argparse
import json
import os
import sys


def _print_json(obj):
    print(json.dumps(obj, default=float))


def cmd_check_physics(args):
    from drake_pns.scene.checks import check_physics

    tasks = [args.task] if args.task else ["striking", "edge_pushing"]
    result = check_physics(tasks=tasks, progress=lambda m: print(m, file=sys.stderr, flush=True))
    if args.json:
        _print_json(result)
    else:
        for key, scene in result["scenes"].items():
            print(f"{key}: friction rel. error {scene['friction_max_rel_error']:.3f}, restitution abs. error "
                  f"{scene['restitution_max_abs_error']:.3f}, max tilt {scene['max_tilt_deg']:.2f} deg, "
                  f"CoM turn {scene['com_offset_turn_deg']:.1f} deg (centred {scene['com_centred_turn_deg']:.1f} deg), "
                  f"e realisable {scene['restitution_range_realisable']}")
        print("passed" if result["passed"] else "FAILED")
    return 0 if result["passed"] else 1


def cmd_calibrate(args):
    from drake_pns.scene.restitution import calibrate_all

    calibrate_all(progress=lambda m: print(m, file=sys.stderr, flush=True))
    return 0


def cmd_bench(args):
    from drake_pns.bench import bench_env

    result = bench_env(args.task, num_envs=args.num_envs, num_workers=args.workers, steps=args.steps,
                       envs_per_plant=args.envs_per_plant)
    if args.json:
        _print_json(result)
    else:
        print(f"{result['env_steps_per_s']:.0f} env steps/s vectorised ({result['num_workers']} workers, "
              f"{result['num_envs']} envs) vs {result['baseline_env_steps_per_s']:.0f} env steps/s hydroelastic "
              f"baseline: ratio {result['ratio']:.1f}")
    return 0


def cmd_demo(args):
    from drake_pns.demo import run_scripted_demo

    summary = run_scripted_demo(task=args.task, seed=args.seed, headless=args.headless,
                                html=args.html, diagram=args.diagram)
    if args.html:
        print(f"wrote {args.html} (open it in a browser; works offline)")
    if args.json:
        _print_json(summary)
    if not args.headless and sys.stdin.isatty():
        try:
            input("meshcat keeps serving the replay; press Enter to exit ")
        except (EOFError, KeyboardInterrupt):
            pass
    return 0


def cmd_train(args):
    import dataclasses

    from tqdm import tqdm

    from drake_pns.config import load_config
    from drake_pns.training.task_policy import TaskPolicyConfig, train_task_policy

    if args.stage != "task_policy":
        print(f"pns: error: stage {args.stage!r} is not implemented yet (available: task_policy)", file=sys.stderr)
        return 2
    config = load_config(TaskPolicyConfig, args.config) if args.config else TaskPolicyConfig()
    env = dataclasses.replace(config.vec.env, task=args.task)
    config = dataclasses.replace(config, vec=dataclasses.replace(config.vec, env=env, seed=args.seed))
    if args.total_steps:
        config = dataclasses.replace(config, total_env_steps=args.total_steps)
    run_dir = args.run_dir or f"runs/{args.task}/task_policy"
    bar = tqdm(total=config.total_env_steps, unit="step", unit_scale=True, desc="task policy")

    def progress(done, total, info):
        bar.n = done
        bar.set_postfix(success=f"{info['success_rate_window']:.2f}", lr=f"{info['learning_rate']:.1e}")
        bar.refresh()

    summary = train_task_policy(config, run_dir, resume=args.resume, progress=progress,
                                log=lambda m: print(m, file=sys.stderr))
    bar.close()
    print(json.dumps(summary))
    return 0


def cmd_sensitivity(args):
    from pathlib import Path

    from tqdm import tqdm

    from drake_pns.plotting import plot_sensitivity
    from drake_pns.sensitivity import save_sensitivity
    from drake_pns.training.sensitivity_stage import DEFAULT_LEVELS, run_sensitivity
    from drake_pns.training.task_policy import load_task_policy

    if args.task == "cartpole":
        print("pns: error: the CartPole sensitivity stage is not implemented yet", file=sys.stderr)
        return 2
    checkpoint = args.checkpoint or f"runs/{args.task}/task_policy/best.pt"
    policy = load_task_policy(checkpoint, args.task)
    out = Path(args.out or f"runs/{args.task}/sensitivity")
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(unit="episode", desc="sensitivity")

    def progress(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    result = run_sensitivity(policy, args.task, levels=DEFAULT_LEVELS, episodes_per_level=args.episodes_per_level,
                             seed=args.seed, progress=progress)
    bar.close()
    save_sensitivity(out / "sensitivity.json", result)
    plot_sensitivity(result, out / "sensitivity.png")
    summary = {"checkpoint": str(checkpoint), "p": result.p, "thresholds": dict(zip(result.names, map(float, result.thresholds))),
               "saturated": [ps.name for ps in result.properties if ps.saturated],
               "peak_success": {ps.name: float(ps.fit.peak()[1]) for ps in result.properties},
               "files": [str(out / "sensitivity.json"), str(out / "sensitivity.png")]}
    print(json.dumps(summary))
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="pns", description="Poke and Strike on Drake")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check-physics", help="measure what each physical property does in every scene")
    c.add_argument("--task", choices=["striking", "edge_pushing"])
    c.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    c.set_defaults(func=cmd_check_physics)

    c = sub.add_parser("calibrate", help="re-measure the restitution calibration of every scene")
    c.set_defaults(func=cmd_calibrate)

    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="what", required=True)
    e = bsub.add_parser("env", help="training-environment throughput")
    e.add_argument("--task", default="striking", choices=["striking", "edge_pushing"])
    e.add_argument("--num-envs", type=int, default=128)
    e.add_argument("--workers", type=int, default=0, help="0 = one per core")
    e.add_argument("--steps", type=int, default=288, help="control steps per environment")
    e.add_argument("--envs-per-plant", type=int, default=4, help="training scenes per plant")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_bench)

    t = sub.add_parser("train", help="train a stage of the pipeline into a run folder")
    t.add_argument("--task", default="striking", choices=["striking", "edge_pushing"])
    t.add_argument("--stage", default="task_policy", help="task_policy (other stages: not yet)")
    t.add_argument("--config", help="YAML file with a TaskPolicyConfig (unknown keys are errors)")
    t.add_argument("--run-dir", help="default runs/<task>/<stage>")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--total-steps", type=int, default=0, help="override the env-step budget")
    t.add_argument("--resume", action="store_true", help="continue from the run folder's last.pt")
    t.set_defaults(func=cmd_train)

    c = sub.add_parser("sensitivity", help="stage 2 alone: task sensitivity, thresholds and figure")
    c.add_argument("--task", default="striking", choices=["striking", "edge_pushing", "cartpole"])
    c.add_argument("--checkpoint", help="task-policy checkpoint (default runs/<task>/task_policy/best.pt)")
    c.add_argument("--episodes-per-level", type=int, default=60)
    c.add_argument("--seed", type=int, default=777)
    c.add_argument("--out", help="output folder (default runs/<task>/sensitivity)")
    c.set_defaults(func=cmd_sensitivity)

    d = sub.add_parser("demo", help="scene in meshcat with a scripted poke and strike")
    d.add_argument("--task", default="striking", choices=["striking", "edge_pushing"])
    d.add_argument("--seed", type=int, default=0, help="seed of the property sample")
    d.add_argument("--headless", action="store_true", help="no meshcat server (for CI)")
    d.add_argument("--html", help="write a standalone meshcat replay to this file")
    d.add_argument("--diagram", help="write the diagram as SVG to this file")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv=None):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    args = build_parser().parse_args(argv)
    from drake_pns.config import ConfigError
    from drake_pns.learning.checkpoints import CheckpointError
    from drake_pns.properties import PropertyError
    from drake_pns.scene.models import ModelFileError
    from drake_pns.scene.restitution import CalibrationError
    from drake_pns.scene.visualization import GraphvizMissingError

    try:
        return args.func(args)
    except (ConfigError, PropertyError, ModelFileError, CalibrationError, GraphvizMissingError, CheckpointError) as err:
        print(f"pns: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
