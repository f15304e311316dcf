"""The `pns` command line: a thin layer over the library."""

import argparse
import json
import os
import sys
from pathlib import Path

from drake_pns.tasks import CARTPOLE, TASKS


def _print_json(obj):
    print(json.dumps(obj, default=float))


def _backend(args):
    """The --backend / --ray-address pair -> drake_pns.parallel.Backend (BackendError when Ray
    is asked for and missing; an unreachable address fails when the episodes start)."""
    from drake_pns.parallel import Backend, check_address, import_ray

    backend = Backend(args.backend, args.ray_address)
    if backend.kind == "ray":
        import_ray()
        check_address(backend.address)
    return backend


def _add_backend_flags(parser):
    parser.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="where the episodes run: this machine's processes (default) or a Ray cluster (pip install -e '.[ray]')",
    )
    parser.add_argument(
        "--ray-address",
        help="with --backend ray: the cluster (host:port or 'auto'; default a local Ray instance)",
    )


def _preset_feet(preset_physics, object_joint):
    """The preset's object_feet where the object stays free, else "rings" (the only feet of a
    planar object): --object-joint planar alone does not clash with a preset's area feet."""
    return preset_physics.object_feet if object_joint == "free" else "rings"


def _check_scene(object_joint, time_step, object_feet):
    """ConfigError for a training scene EnvConfig would reject: a --time-step [s] the plant cannot
    take, or area feet on planar joints."""
    from drake_pns.config import EnvConfig

    EnvConfig(object_joint=object_joint, time_step=time_step or 0.0, object_feet=object_feet)


def _add_scene_flags(parser, joint_help, step_help, joint_default="planar"):
    """--object-joint, --time-step and --object-feet: the training scene a command measures
    (EnvConfig's); --object-feet defaults as --object-joint does (None: the preset's)."""
    parser.add_argument("--object-joint", choices=["planar", "free"], default=joint_default, help=joint_help)
    parser.add_argument("--time-step", type=_seconds, default=None, metavar="SECONDS", help=step_help)
    parser.add_argument(
        "--object-feet",
        choices=["rings", "area"],
        default=None if joint_default is None else "rings",
        help="the free training object's contact spheres (EnvConfig.object_feet): rings (shipped) or area "
        "(evenly spread, with a mid-height pusher band); default "
        + ("the preset's" if joint_default is None else "rings"),
    )


def _seconds(text):
    """A time [s] given as a number or a fraction such as 1/144."""
    num, _, den = text.partition("/")
    try:
        return float(num) / float(den) if den else float(num)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a time in seconds: {text!r}") from None


def cmd_check_physics(args):
    from drake_pns.scene.checks import check_physics
    from drake_pns.training.pipeline import PipelineConfig

    tasks = [args.task] if args.task else ["striking", "edge_pushing"]
    # each task's training scene as its pipeline preset trains it, unless a flag says otherwise
    physics = {}
    for task in tasks:
        preset = PipelineConfig.for_task(task).physics
        joint = args.object_joint or preset.object_joint
        physics[task] = (
            joint,
            args.time_step if args.time_step is not None else (preset.time_step or None),
            args.object_feet or _preset_feet(preset, joint),
        )
        _check_scene(*physics[task])
    result = check_physics(
        tasks=tasks,
        progress=lambda m: print(m, file=sys.stderr, flush=True),
        physics=physics,
    )
    if args.json:
        _print_json(result)
    else:
        for key, scene in result["scenes"].items():
            print(
                f"{key}: friction rel. error {scene['friction_max_rel_error']:.3f}, restitution abs. error "
                f"{scene['restitution_max_abs_error']:.3f}, max tilt {scene['max_tilt_deg']:.2f} deg, "
                f"CoM turn {scene['com_offset_turn_deg']:.1f} deg (centred {scene['com_centred_turn_deg']:.1f} deg), "
                f"e realisable {scene['restitution_range_realisable']}, "
                f"slide abs. error {1000 * scene['slide_max_abs_error_m']:.1f} mm"
            )
            if "com_turn_max_abs_error_deg" in scene:
                print(
                    f"{key} vs hifi: CoM turn error {scene['com_turn_max_abs_error_deg']:.1f} deg, "
                    f"final position error {1000 * scene['com_final_position_max_error_m']:.1f} mm, "
                    f"friction radius about the CoM {_mm(scene['friction_radius_about_com_m'])} "
                    f"(reference {_mm(scene['reference_friction_radius_about_com_m'])}, "
                    f"worst rel. error {scene['com_friction_radius_max_rel_error']:.2f})"
                )
        print("passed" if result["passed"] else "FAILED")
    return 0 if result["passed"] else 1


def _mm(radii):
    """{"<offset>": radius [m]} -> "offset: radius mm, ..." for check-physics' text output."""
    return ", ".join(f"{k}: {1000 * v:.1f} mm" for k, v in radii.items())


def cmd_calibrate(args):
    def progress(m):
        print(m, file=sys.stderr, flush=True)

    if args.what == "arm":
        from drake_pns.scene.arm_calibration import calibrate_arm, write_arm_response
        from drake_pns.scene.arm_response import path_for

        task = args.task or "striking"
        data = calibrate_arm(task, args.mount, progress=progress)
        out = args.output or path_for(task)
        write_arm_response(data, out)
        w = data["worst"]
        print(
            f"wrote {out}: joint speed <= {w['qdot_max_ratio']:.3f}, effort <= {w['effort_max_ratio']:.3f}, "
            f"position <= {w['q_max_ratio']:.3f} of the data sheet; {1000 * w['past_edge']:.1f} mm past an edge"
        )
        return 0
    from drake_pns.scene.restitution_calibration import calibrate_all

    _check_scene(args.object_joint, args.time_step, args.object_feet)
    fidelities = ("training", "hifi") if args.scene == "all" else (args.scene,)
    tasks = [args.task] if args.task else ["striking", "edge_pushing"]
    calibrate_all(
        tasks,
        fidelities,
        progress=progress,
        object_joint=args.object_joint,
        time_step=args.time_step,
        object_feet=args.object_feet,
    )
    return 0


def cmd_bench(args):
    from dataclasses import replace

    from drake_pns.bench import bench_env
    from drake_pns.training.pipeline import PipelineConfig

    physics = PipelineConfig.for_task(args.task).physics
    if args.object_joint is not None:
        physics = replace(
            physics, object_joint=args.object_joint, object_feet=_preset_feet(physics, args.object_joint)
        )
    if args.time_step is not None:
        physics = replace(physics, time_step=args.time_step)
    if args.object_feet is not None:
        physics = replace(physics, object_feet=args.object_feet)
    result = bench_env(
        args.task,
        num_envs=args.num_envs,
        num_workers=args.workers,
        steps=args.steps,
        envs_per_plant=args.envs_per_plant,
        physics=physics,
        profile=args.profile,
    )
    if args.json:
        _print_json(result)
    else:
        print(
            f"{result['env_steps_per_s']:.0f} env steps/s vectorised ({result['num_workers']} workers, "
            f"{result['num_envs']} envs) vs {result['baseline_env_steps_per_s']:.0f} env steps/s hydroelastic "
            f"baseline: ratio {result['ratio']:.1f}"
        )
        if "profile" in result:
            shares = ", ".join(f"{k} {100 * v:.0f} %" for k, v in result["profile"]["shares"].items())
            print(f"one environment's step: {shares}; worker efficiency {result['worker_efficiency']:.2f}")
    return 0


def cmd_demo(args):
    from drake_pns.demo import DemoError, parse_properties, run_deployed_demo, run_scripted_demo

    try:
        overrides = parse_properties(args.properties)
        if args.scripted:
            if args.plot or args.checkpoints:
                print(
                    "pns: error: --plot and --checkpoints need the learned-policy demo (without --scripted)",
                    file=sys.stderr,
                )
                return 2
            props = None
            if overrides:
                from drake_pns.demo import demo_properties

                props = demo_properties(args.task, args.seed, overrides)[0]
            summary = run_scripted_demo(
                task=args.task,
                seed=args.seed,
                properties=props,
                headless=args.headless,
                html=args.html,
                diagram=args.diagram,
                port=args.port,
            )
        else:
            summary = run_deployed_demo(
                args.task,
                checkpoints=args.checkpoints,
                seed=args.seed,
                properties=overrides,
                headless=args.headless,
                html=args.html,
                diagram=args.diagram,
                plot=args.plot,
                port=args.port,
                max_time_s=args.max_time,
            )
    except DemoError as err:
        print(f"pns: error: {err}", file=sys.stderr)
        return 2
    for path, what in (
        (args.html, "meshcat replay (opens offline in a browser)"),
        (args.diagram, "diagram SVG"),
        (args.plot, "estimate plot"),
    ):
        if path:
            print(f"wrote {path}: {what}")
    if args.json:
        _print_json(summary)
    if not args.headless and sys.stdin.isatty():
        try:
            input("meshcat keeps serving the replay; press Enter to exit ")
        except (EOFError, KeyboardInterrupt):
            pass
    return 0


def _int_list(text, flag):
    from drake_pns.config import ConfigError

    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: comma-separated integers") from None


def _default_reference(task):
    """`pns baselines`' reference without --run-dir: the finished run runs/<task> if there is
    one, else the shipped bundle (models/checkpoints/<task>/)."""
    from drake_pns.bundle import shipped_checkpoints

    run = Path("runs") / task
    return str(run) if (run / "deploy").exists() else str(shipped_checkpoints(task))


def cmd_baselines(args):
    from drake_pns.baselines import METHODS, BaselinesConfig, run_baselines
    from drake_pns.bundle import shipped_checkpoints

    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip()) if args.methods else METHODS
    config = BaselinesConfig(
        task=args.task,
        run_dir=args.run_dir or _default_reference(args.task),
        methods=methods,
        seeds=_int_list(args.seeds, "--seeds"),
        episodes=args.episodes,
        seed=args.seed,
        budget_env_steps=args.budget,
        workers=args.workers,
    )
    out = args.out or str(shipped_checkpoints(args.task) / "results.json")
    results = run_baselines(config, out, log=lambda m: print(m, file=sys.stderr, flush=True))
    print(f"results: {out}", file=sys.stderr)
    if args.json:
        _print_json(results)
    return 0


def _evaluate_world(sim, bundle, args, backend, desc, **extra):
    """One world's one-shot episodes (args.episodes from args.seed on args.workers) with a
    progress bar: the training simulator or hifi (evaluate_one_shot) or the iiwa
    (evaluate_deployed); `extra` goes to the evaluation. -> (summary, records)."""
    from tqdm import tqdm

    if sim == "iiwa":
        from drake_pns.deploy.evaluate import evaluate_deployed as evaluate
    else:
        from drake_pns.evaluation import evaluate_one_shot as evaluate

        extra = {"fidelity": sim, **extra}
    bar = tqdm(total=args.episodes, desc=desc, unit="episode", file=sys.stderr)

    def progress(done, total):
        bar.n = done
        bar.refresh()

    try:
        return evaluate(
            bundle,
            episodes=args.episodes,
            seed=args.seed,
            workers=args.workers,
            progress=progress,
            backend=backend,
            **extra,
        )
    finally:
        bar.close()


def cmd_sim2sim(args):

    from drake_pns.demo import DemoError, load_demo_bundle
    from drake_pns.parallel import use_backend

    if args.episodes < 1:
        print("pns: error: --episodes must be >= 1", file=sys.stderr)
        return 2
    try:
        bundle = load_demo_bundle(args.task, args.checkpoints, scripted_hint=False)
    except DemoError as err:
        print(f"pns: error: {err}", file=sys.stderr)
        return 2
    backend = _backend(args)
    worlds = [w.strip() for w in args.sims.split(",") if w.strip()]
    unknown = [w for w in worlds if w not in SIM2SIM_WORLDS]
    if unknown or "training" not in worlds or len(set(worlds)) < 2:
        print(
            f"pns: error: --sims {args.sims!r}: name training and at least one of hifi, iiwa "
            f"(known: {', '.join(SIM2SIM_WORLDS)})",
            file=sys.stderr,
        )
        return 2
    worlds = [w for w in SIM2SIM_WORLDS if w in worlds]
    summaries, records = {}, {}
    with use_backend(backend):  # one Ray connection for the three worlds
        for sim in worlds:
            extra = {"max_time_s": args.max_time} if sim == "iiwa" else {}
            summaries[sim], records[sim] = _evaluate_world(
                sim, bundle, args, backend, f"sim2sim ({sim})", **extra
            )
    result = sim2sim_result(args, bundle, summaries, records)
    if args.json:
        _print_json(result)
    else:
        for sim in worlds:
            s = summaries[sim]
            lo, hi = s["success_rate_ci95"]
            bias = s["per_property_bias"].get("dynamic_friction")
            print(
                f"{sim:>8}: success {s['success_rate']:.3f} (95 % CI {lo:.3f}-{hi:.3f}), exploration "
                f"{s['exploration_time_s_mean']:.2f} s mean, failures {s['failure_rate']:.2f}"
                + ("" if bias is None else f", dynamic-friction bias {bias:+.3f}")
            )
        for sim, key in (("iiwa", "gap"), ("hifi", "gap_hifi")):
            if sim in summaries:
                paired = result["paired" if sim == "iiwa" else "paired_hifi"]
                print(
                    f"{key} (training - {sim}): {result[key]:+.3f} over {args.episodes} paired episodes {paired}"
                )
    return 0


SIM2SIM_WORLDS = ("training", "hifi", "iiwa")


def _paired(a_records, b_records, a, b):
    """The same objects in two worlds, episode by episode (McNemar-style counts)."""
    pairs = list(zip(a_records, b_records))
    return {
        "both": sum(x.success and y.success for x, y in pairs),
        f"{a}_only": sum(x.success and not y.success for x, y in pairs),
        f"{b}_only": sum(y.success and not x.success for x, y in pairs),
        "neither": sum(not (x.success or y.success) for x, y in pairs),
    }


def sim2sim_result(args, bundle, summaries, records):
    """The `pns sim2sim --json` object (keys are a public interface, README): per world its
    summary and success_rate_<world>; gap = training - iiwa with `paired` counts, gap_hifi =
    training - hifi with `paired_hifi`; iiwa_joint_speed_max_ratio."""
    result = {
        "task": args.task,
        "seed": args.seed,
        "episodes": args.episodes,
        "checkpoints": bundle.folder,
        "max_time_s": args.max_time,
        "physics": bundle.physics.to_dict(),
    }
    for sim, summary in summaries.items():
        result[f"success_rate_{sim}"] = summary["success_rate"]
    train = summaries["training"]["success_rate"]
    if "iiwa" in summaries:
        result["gap"] = train - summaries["iiwa"]["success_rate"]
        result["paired"] = _paired(records["training"], records["iiwa"], "training", "iiwa")
        # the largest joint speed over its data-sheet limit in any iiwa episode (> 1: exceeded)
        result["iiwa_joint_speed_max_ratio"] = summaries["iiwa"]["iiwa_joint_speed_max_ratio"]
    if "hifi" in summaries:
        result["gap_hifi"] = train - summaries["hifi"]["success_rate"]
        result["paired_hifi"] = _paired(records["training"], records["hifi"], "training", "hifi")
    result.update(summaries)
    return result


def cmd_train(args):
    import dataclasses

    from tqdm import tqdm

    from drake_pns.config import ConfigError, config_yaml
    from drake_pns.training.pipeline import STAGES, load_pipeline_config, run_pipeline

    # The task's preset, then each --config file in order, then the flags below.
    config = load_pipeline_config(args.task, args.config or ())
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    if args.stage is not None and args.stage not in STAGES:
        raise ConfigError(f"unknown stage {args.stage!r}; stages: {', '.join(STAGES)}")
    if args.total_steps:
        if args.stage not in ("task_policy", "exploration"):
            raise ConfigError(
                "--total-steps needs --stage task_policy or --stage exploration "
                "(for a full run use --task-policy-steps / --exploration-steps)"
            )
        if args.stage == "task_policy":
            args.task_policy_steps = args.total_steps
        else:
            args.exploration_steps = args.total_steps
    if args.task_policy_steps:
        config = dataclasses.replace(
            config,
            task_policy=dataclasses.replace(config.task_policy, total_env_steps=args.task_policy_steps),
        )
    if args.exploration_steps:
        config = dataclasses.replace(
            config,
            exploration=dataclasses.replace(config.exploration, total_env_steps=args.exploration_steps),
        )
    if args.print_config:
        print(config_yaml(config.resolved()), end="")  # the text run_pipeline writes to config.yaml
        return 0
    run_dir = args.run_dir or f"runs/{args.task}"
    bars = {}

    def progress(stage, done, total, info=None):
        bar = bars.get(stage)
        if bar is None:
            bar = bars[stage] = tqdm(
                total=total, desc=stage, unit="step" if info is not None else "episode", unit_scale=True
            )
        bar.n = done
        if info:
            keys = ("success_rate_window", "accurate_at_end_rate", "learning_rate")
            bar.set_postfix({k.replace("_rate", ""): f"{info[k]:.2g}" for k in keys if k in info})
        bar.refresh()

    from drake_pns.parallel import use_backend

    with use_backend(_backend(args)):
        report = run_pipeline(
            config,
            run_dir,
            stages=[args.stage] if args.stage else None,
            resume=args.resume,
            progress=progress,
            log=lambda m: print(m, file=sys.stderr, flush=True),
            workers=args.workers,
        )
    for bar in bars.values():
        bar.close()
    print(json.dumps({"run_dir": run_dir, "stages": report}, default=float))
    return 0


def cmd_evaluate(args):
    from pathlib import Path

    from drake_pns.bundle import load_bundle, shipped_checkpoints
    from drake_pns.evaluation import records_to_jsonable
    from drake_pns.io import write_json_atomic
    from drake_pns.switching import LABELS

    folder = Path(args.checkpoints) if args.checkpoints else shipped_checkpoints(args.task)
    bundle = load_bundle(folder, args.task)
    backend = _backend(args)
    if args.episodes < 1:
        print("pns: error: --episodes must be >= 1", file=sys.stderr)
        return 2
    if args.privileged and args.sim == "iiwa":
        print("pns: error: --privileged runs in the training or hifi world, not on the iiwa", file=sys.stderr)
        return 2
    extra = {} if args.sim == "iiwa" else {"privileged": args.privileged}
    summary, records = _evaluate_world(args.sim, bundle, args, backend, f"evaluate ({args.sim})", **extra)
    summary = {**summary, "seed": args.seed, "checkpoints": str(folder)}
    if args.records:
        write_json_atomic(args.records, {"summary": summary, "episodes": records_to_jsonable(records)})
    if args.json:
        _print_json(summary)
    else:
        for i, r in enumerate(records):
            print(
                f"episode {i:4d}: {'success' if r.success else 'failure'}, exploration {r.switch_time_s:.2f} s "
                f"(decided by {LABELS.get(r.switch_reason, 'no switch')}), |error| "
                + ", ".join(
                    f"{n} {abs(e - t):.3g}"
                    for n, e, t in zip(bundle.property_names, r.estimated_properties, r.true_properties)
                )
            )
        lo, hi = summary["success_rate_ci95"]
        decided = ", ".join(f"{LABELS[k]} {v}" for k, v in summary["switch_decided_by"].items())
        print(
            f"success rate {summary['success_rate']:.3f} (95 % CI {lo:.3f}-{hi:.3f}) over {summary['episodes']} "
            f"episodes, exploration {summary['exploration_time_s_mean']:.2f} s mean / "
            f"{summary['exploration_time_s_p90']:.2f} s p90, switched by uncertainty {summary['switched_rate']:.2f} "
            f"(switches decided by {decided}), exploration success {summary['exploration_success_rate']:.3f}"
        )
    return 0


def cmd_sensitivity(args):
    from pathlib import Path

    from tqdm import tqdm

    from drake_pns.bundle import load_task_policy
    from drake_pns.plotting import plot_sensitivity
    from drake_pns.sensitivity import save_sensitivity
    from drake_pns.training.sensitivity_stage import DEFAULT_LEVELS, run_sensitivity

    # Trains nothing: the task policy comes from --checkpoint (CartPole's is trained by
    # analysis/cartpole_sensitivity.py, which also runs this sweep).
    checkpoint = args.checkpoint or f"runs/{args.task}/task_policy/best.pt"
    if args.task == CARTPOLE and not Path(checkpoint).is_file():
        print(
            f"pns: error: no CartPole task policy at {checkpoint}; train one with "
            "python analysis/cartpole_sensitivity.py or pass --checkpoint",
            file=sys.stderr,
        )
        return 2
    policy = load_task_policy(checkpoint, args.task)
    out = Path(args.out or f"runs/{args.task}/sensitivity")
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(unit="episode", desc="sensitivity")

    def progress(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    result = run_sensitivity(
        policy,
        args.task,
        levels=DEFAULT_LEVELS,
        episodes_per_level=args.episodes_per_level,
        seed=args.seed,
        progress=progress,
    )
    bar.close()
    save_sensitivity(out / "sensitivity.json", result)
    plot_sensitivity(result, out / "sensitivity.png")
    summary = {
        "checkpoint": str(checkpoint),
        "p": result.p,
        "thresholds": dict(zip(result.names, map(float, result.thresholds))),
        "saturated": [ps.name for ps in result.properties if ps.saturated],
        "peak_success": {ps.name: float(ps.fit.peak()[1]) for ps in result.properties},
        "files": [str(out / "sensitivity.json"), str(out / "sensitivity.png")],
    }
    print(json.dumps(summary))
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="pns", description="Poke and Strike on Drake")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check-physics", help="measure what each physical property does in every scene")
    c.add_argument("--task", choices=list(TASKS))
    c.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    _add_scene_flags(
        c,
        "the training scene's object: planar joints or a free body (EnvConfig.object_joint; default: "
        "each task's pipeline preset, drake_pns/configs/<task>.yaml)",
        "the training scene's time step [s] (default: each task's preset, 1/72 where it sets none; "
        "must divide 1/24 s), e.g. 1/144",
        joint_default=None,
    )
    c.set_defaults(func=cmd_check_physics)

    c = sub.add_parser(
        "calibrate", help="re-measure the restitution calibration of every scene, or the arm's response"
    )
    c.add_argument(
        "what",
        nargs="?",
        default="restitution",
        choices=("restitution", "arm"),
        help="restitution (default): every scene's restitution map; arm: the deployed iiwa's tip "
        "response to strike and poke commands (models/calibration/arm_response.json)",
    )
    c.add_argument(
        "--task",
        choices=["striking", "edge_pushing"],
        help="restitution: one task (default both); arm: whose arm setup (default striking)",
    )
    c.add_argument(
        "--scene",
        choices=("all", "training", "hifi"),
        default="all",
        help="restitution: which scenes to re-measure (default all)",
    )
    _add_scene_flags(
        c,
        "restitution: the training scene's object (EnvConfig.object_joint); its own calibration key",
        "restitution: the training scene's time step [s] (default 1/72), e.g. 1/168",
    )
    c.add_argument("--mount", help="arm: iiwa mount (default: the Striking task's, side)")
    c.add_argument(
        "--output",
        help="arm: where to write the JSON (default models/calibration/arm_response.json, "
        "arm_response_<task>.json for other tasks)",
    )
    c.set_defaults(func=cmd_calibrate)

    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="what", required=True)
    e = bsub.add_parser("env", help="training-environment throughput")
    e.add_argument("--task", default="striking", choices=list(TASKS))
    e.add_argument("--num-envs", type=int, default=128)
    e.add_argument("--workers", type=int, default=0, help="0 = one per core")
    e.add_argument("--steps", type=int, default=288, help="control steps per environment")
    e.add_argument(
        "--envs-per-plant", type=int, default=0, help="training scenes per plant (0 = by the scene)"
    )
    _add_scene_flags(
        e,
        "training object (default: the task preset's physics)",
        "training time step [s] (default: the preset's)",
        joint_default=None,
    )
    e.add_argument(
        "--profile",
        action="store_true",
        help="also profile one environment's step (Drake, arm response, Python, resets) and the workers' efficiency",
    )
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_bench)

    t = sub.add_parser("train", help="train the pipeline (every stage in order, or one with --stage)")
    t.add_argument("--task", default="striking", choices=list(TASKS))
    t.add_argument(
        "--stage", help="run one stage: task_policy, sensitivity, exploration, uncertainty_thresholds"
    )
    t.add_argument(
        "--config",
        action="append",
        metavar="FILE",
        help="YAML file of PipelineConfig keys laid over the task's preset (drake_pns/configs/<task>.yaml); "
        "repeatable, a later file wins; --seed and the step flags win over every file; unknown keys are errors",
    )
    t.add_argument(
        "--print-config", action="store_true", help="print the resolved config.yaml and exit without training"
    )
    t.add_argument("--run-dir", help="default runs/<task>")
    t.add_argument("--seed", type=int, default=None, help="the one seed (default: the config's, 0)")
    t.add_argument("--total-steps", type=int, default=0, help="PPO env-step budget of the --stage trained")
    t.add_argument(
        "--task-policy-steps",
        type=int,
        default=0,
        help="override the task policy's PPO env-step budget (warm-start steps come on top)",
    )
    t.add_argument(
        "--exploration-steps",
        type=int,
        default=0,
        help="override the exploration PPO env-step budget (warm start and refit on top)",
    )
    t.add_argument("--workers", type=int, default=0, help="simulation worker processes (0 = one per core)")
    _add_backend_flags(t)
    t.add_argument("--resume", action="store_true", help="skip finished stages, resume the interrupted one")
    t.set_defaults(func=cmd_train)

    v = sub.add_parser("evaluate", help="one-shot evaluation of trained checkpoints")
    v.add_argument("--task", default="striking", choices=list(TASKS))
    v.add_argument("--checkpoints", help="checkpoint folder (default models/checkpoints/<task>)")
    v.add_argument("--episodes", type=int, default=100)
    v.add_argument("--seed", type=int, default=20261213)
    v.add_argument(
        "--sim",
        default="training",
        choices=["training", "hifi", "iiwa"],
        help="training: the training simulator (the bundle's physics); hifi: the hydroelastic free-object "
        "scene at 2 ms with the same pusher (the physics gap without the arm); iiwa: the deployed iiwa diagram",
    )
    v.add_argument("--workers", type=int, default=0, help="0 = one per core")
    v.add_argument(
        "--privileged",
        action="store_true",
        help="the task policy alone on the true properties (no exploration, no estimate); same JSON keys",
    )
    v.add_argument("--records", help="write every episode's record (JSON) to this file")
    _add_backend_flags(v)
    v.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object as the last line"
    )
    v.set_defaults(func=cmd_evaluate)

    c = sub.add_parser("sensitivity", help="stage 2 alone: task sensitivity, thresholds and figure")
    c.add_argument("--task", default="striking", choices=[*TASKS, CARTPOLE])
    c.add_argument("--checkpoint", help="task-policy checkpoint (default runs/<task>/task_policy/best.pt)")
    c.add_argument("--episodes-per-level", type=int, default=60)
    c.add_argument("--seed", type=int, default=777)
    c.add_argument("--out", help="output folder (default runs/<task>/sensitivity)")
    c.set_defaults(func=cmd_sensitivity)

    d = sub.add_parser(
        "demo", help="one poke-and-strike episode of the learned policies on the iiwa, in meshcat"
    )
    d.add_argument("--task", default="striking", choices=list(TASKS))
    d.add_argument("--checkpoints", help="checkpoint folder (default models/checkpoints/<task>)")
    d.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the property draw (episode 0 of `pns evaluate --sim iiwa --seed S`)",
    )
    d.add_argument("--properties", help="override drawn values: name=value,... (physical units, checked)")
    d.add_argument("--headless", action="store_true", help="no meshcat server (for CI)")
    d.add_argument("--port", type=int, help="meshcat port (default: the first free one from 7000)")
    d.add_argument("--html", help="write a standalone meshcat replay to this file")
    d.add_argument("--diagram", help="write the diagram as SVG to this file")
    d.add_argument("--plot", help="write estimates +- std vs time, true values and the switch as PNG")
    d.add_argument("--max-time", type=float, help="cap on the simulated time [s] (quick checks)")
    d.add_argument(
        "--scripted",
        action="store_true",
        help="the older scene-only demo: planar pusher, scripted poke and strike, no learned policies",
    )
    d.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object as the last line"
    )
    d.set_defaults(func=cmd_demo)

    c = sub.add_parser(
        "sim2sim",
        help="the same one-shot episodes in the training simulator, the hydroelastic scene and on the iiwa",
    )
    _add_backend_flags(c)
    c.add_argument(
        "--sims",
        default="training,hifi,iiwa",
        help="comma-separated worlds: training and at least one of hifi, iiwa (default all three)",
    )
    c.add_argument("--task", default="striking", choices=list(TASKS))
    c.add_argument("--checkpoints", help="checkpoint folder (default models/checkpoints/<task>)")
    c.add_argument("--episodes", type=int, default=50)
    c.add_argument("--seed", type=int, default=20261213)
    c.add_argument("--workers", type=int, default=0, help="0 = one per core")
    c.add_argument(
        "--max-time",
        type=float,
        help="cap on each iiwa episode's simulated time [s] (quick checks; biases the gap)",
    )
    c.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    c.set_defaults(func=cmd_sim2sim)

    c = sub.add_parser(
        "baselines",
        help="the paper's comparisons: train each method on our budget, evaluate all on the same episodes",
    )
    c.add_argument("--task", default="striking", choices=["striking", "edge_pushing"])
    c.add_argument(
        "--run-dir",
        help="our reference: a pipeline run folder or a shipped bundle (default runs/<task> if finished, "
        "else models/checkpoints/<task>; a bundle's methods run in runs/<task>_baselines)",
    )
    c.add_argument("--methods", help="comma-separated (default every built one; drake_pns.baselines)")
    c.add_argument("--seeds", default="0", help="comma-separated training seeds (default 0)")
    c.add_argument("--episodes", type=int, default=500)
    c.add_argument("--seed", type=int, default=424242, help="evaluation seed (the same episodes for all)")
    c.add_argument(
        "--budget", type=int, default=0, help="env steps per method and seed (0 = the reference run's)"
    )
    c.add_argument("--out", help="results file (default models/checkpoints/<task>/results.json)")
    c.add_argument("--workers", type=int, default=0, help="0 = one per core")
    c.add_argument(
        "--json", action="store_true", help="print the results as one JSON object as the last line"
    )
    c.set_defaults(func=cmd_baselines)
    return p


def main(argv=None):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    args = build_parser().parse_args(argv)
    from drake_pns.config import ConfigError
    from drake_pns.learning.checkpoints import CheckpointError
    from drake_pns.parallel import BackendError
    from drake_pns.properties import PropertyError
    from drake_pns.scene.arm_response import ArmResponseMismatch, ArmResponseMissing
    from drake_pns.scene.models import ModelFileError
    from drake_pns.scene.restitution import CalibrationError
    from drake_pns.scene.visualization import GraphvizMissingError
    from drake_pns.training import PipelineError

    try:
        return args.func(args)
    except (
        ConfigError,
        PropertyError,
        ModelFileError,
        CalibrationError,
        GraphvizMissingError,
        CheckpointError,
        PipelineError,
        BackendError,
        ArmResponseMismatch,
        ArmResponseMissing,
    ) as err:
        print(f"pns: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
