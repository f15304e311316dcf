"""`pns demo` before trained policies exist: the hydroelastic Striking or Edge Pushing scene with
the planar pusher, a scripted poke and strike, meshcat, and a printed summary. (The deployed
diagram with the iiwa and the learned policies replaces the scripted policy in a later stage.)"""

import time

import numpy as np

from drake_pns import layout
from drake_pns.config import EnvConfig
from drake_pns.envs.scripted import scripted_action
from drake_pns.properties import property_set


def run_scripted_demo(task="striking", seed=0, properties=None, headless=False, html=None,
                      diagram=None, duration=6.0, out=print):
    from pydrake.geometry import Meshcat, MeshcatParams

    from drake_pns.envs.drake_env import ManipulationEnv

    pset = property_set(task)
    rng = np.random.default_rng(seed)
    props = pset.sample(rng) if properties is None else pset.check(properties)
    meshcat = None
    if not headless or html:
        meshcat = Meshcat(MeshcatParams(host="localhost", port=0) if headless else MeshcatParams())
        if not headless:
            out(f"meshcat: {meshcat.web_url()}")
    env = ManipulationEnv(EnvConfig(task=task, observation_noise=False), fidelity="hifi", meshcat=meshcat)
    sim = env.sim
    if diagram:
        from drake_pns.scene.visualization import SaveDiagramSvg

        SaveDiagramSvg(sim.diagram, diagram)
    L = layout.LAYOUTS[task]
    obs = env.reset(rng, properties=props, initial_state=((*L.object_start, 0.0), L.pusher_start))
    if sim.visualizer is not None:
        sim.visualizer.StartRecording(False)
    target = env.target
    t, result = 0.0, None
    start = time.perf_counter()
    while t < duration and not (result and (result.terminated or result.truncated)):
        action = scripted_action(task, obs[None], target[None], np.array([t]))[0]
        result = env.step(action)  # the environment's action scaling, rewards and outcomes
        obs = result.obs
        t += env.control_dt
    wall = time.perf_counter() - start
    if sim.visualizer is not None:
        sim.visualizer.StopRecording()
        sim.visualizer.PublishRecording()
        if html:
            with open(html, "w") as f:
                f.write(meshcat.StaticHtml())
    pose = sim.object_pose()
    summary = {
        "task": task,
        "seed": seed,
        "policy": "scripted",
        "success": bool(result.success),
        "failure": bool(result.failure),
        "true_properties": pset.to_mapping(props),
        "object_final_xy_m": [float(pose[0]), float(pose[1])],
        "target_xy_m": [float(v) for v in target],
        "sim_time_s": t,
        "realtime_factor": t / wall,
    }
    out(f"properties (seed {seed}): " + ", ".join(f"{k}={v:.3g}" for k, v in summary["true_properties"].items()))
    out(f"object stopped at ({pose[0]:.3f}, {pose[1]:.3f}) m, target ({target[0]:.2f}, {target[1]:.2f}) m: "
        f"{'success' if result.success else 'no success'}; {t:.2f} s simulated at {t / wall:.1f}x real time")
    return summary
