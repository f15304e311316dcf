"""Physics checks: does each property mean what it says in every scene? (`pns check-physics`)

Each measurement runs the real scene:
- friction: the object launched along +x at each of SLIDE_SPEEDS must slide v^2 / (2 mu_d g):
  relative error over FRICTION_SPEEDS, absolute error [m] over all SLIDE_SPEEDS;
- restitution: a pusher strike at the task's impact speeds and masses must give the requested e
  (absolute error), over the task's sampling range;
- tilt: after the fastest strike the task uses, the object's tilt stays under 5 degrees;
- CoM: a puck with its CoM offset across the strike direction turns more than a centred one;
  and objects with the CoM offset across the push, poked and struck by the same command in the
  training scene and in the hydroelastic one, come to rest with the same yaw and position.
"""

import numpy as np

from drake_pns import layout
from drake_pns.properties import property_set
from drake_pns.scene.apply import object_unit_inertia
from drake_pns.scene.restitution import MAX_ABS_ERROR
from drake_pns.scene.restitution_calibration import APPROACH_GAPS, IMPACT_SPEEDS, MASSES, measure_restitution
from drake_pns.scene.sim import SceneSim
from drake_pns.tasks import TASKS, get_task

LAUNCH_SPEED = 1.0  # [m/s]
SLIDE_SPEEDS = (0.3, 0.6, 1.0)  # launch speeds of the slide checks [m/s]
FRICTION_SPEEDS = (0.6, 1.0)  # the speeds friction_max_rel_error is taken over [m/s]
FRICTIONS = (0.05, 0.15, 0.3)
MAX_TILT_DEG = 5.0
RESTITUTION_MAX_ABS_ERROR = MAX_ABS_ERROR  # [-], scene/restitution.py


def _props(pset, **values):
    p = pset.nominal()
    for k, v in values.items():
        p[pset.index(k)] = v
    return p


SETTLE_TIME = 0.1  # let a compliant object settle into the table before launching it [s]


def sliding_distance(sim, props, v0=LAUNCH_SPEED, max_time=4.0):
    """Launch the settled object at v0 [m/s] along +x (pusher far away); return the distance [m]."""
    sim.reset(props, (-0.5, 0.0, 0.0), (-0.7, 0.3))
    sim.advance(SETTLE_TIME)
    sim.set_object_velocity((v0, 0.0, 0.0))
    x0 = sim.object_pose()[0]
    t = 0.0
    while t < max_time:
        sim.advance(0.05)
        t += 0.05
        if np.hypot(*sim.object_velocity()[:2]) < 1e-3:
            break
    return sim.object_pose()[0] - x0


def check_friction(sim, speeds=None, frictions=None):
    """Slide distances against v^2 / (2 mu g): returns (largest relative error over the speeds
    in FRICTION_SPEEDS, largest absolute error [m] over all `speeds`, the signed errors [m] by
    "mu/v")."""
    pset = property_set(sim.task)
    rel, signed = [], {}
    for mu in FRICTIONS if frictions is None else frictions:
        for v0 in SLIDE_SPEEDS if speeds is None else speeds:
            d = sliding_distance(sim, _props(pset, dynamic_friction=mu, static_friction=mu), v0=v0)
            expected = v0**2 / (2.0 * mu * layout.GRAVITY)
            signed[f"{mu:g}/{v0:g}"] = d - expected
            if v0 in FRICTION_SPEEDS:
                rel.append(abs(d - expected) / expected)
    return max(rel, default=0.0), max(abs(e) for e in signed.values()), signed


def check_restitution(sim, n_levels=4):
    """Worst |measured - requested| e at each of n_levels requested values over the sampled
    range, across the task's impact speeds, the mass range and three impact phases."""
    pset = property_set(sim.task)
    lo, hi = pset.low[pset.index("restitution")], pset.high[pset.index("restitution")]
    by_level = {}
    for e in np.linspace(lo, hi, n_levels):
        worst = 0.0
        for v in IMPACT_SPEEDS[sim.task]:
            for m in MASSES:
                for gap in APPROACH_GAPS:
                    measured = measure_restitution(sim, _props(pset, restitution=e, mass=m), v, approach=gap)
                    worst = max(worst, abs(measured - e))
        by_level[f"{e:.3f}"] = worst
    return by_level


def strike_tilt_and_turn(sim, com_y, speed):
    """Strike the object along +x at `speed` with its CoM at (0, com_y); returns
    (max tilt [deg], |yaw change| [deg]) over 1.5 s."""
    pset = property_set(sim.task)
    half = get_task(sim.task).object.half_extent
    # mu = 0.2 keeps the fastest strike's slide (v^2 / (2 mu g) = 0.37 m at 1.2 m/s) on the table.
    props = _props(pset, com_y=com_y, mass=0.1, dynamic_friction=0.2, static_friction=0.2)
    sim.reset(props, (0.0, 0.0, 0.0), (-(half + layout.PUSHER_RADIUS + 0.02), 0.0))
    sim.command((speed, 0.0))
    max_tilt, t = 0.0, 0.0
    yaw = 0.0
    prev = sim.object_pose()[2]
    region = get_task(sim.task).layout.object_region
    while t < 1.5 and region.contains(*sim.object_pose()[:2]):
        sim.advance(1.0 / 96.0)
        t += 1.0 / 96.0
        if t > 0.1:
            sim.command((0.0, 0.0))
        max_tilt = max(max_tilt, sim.object_tilt_deg())
        cur = sim.object_pose()[2]
        yaw += (cur - prev + np.pi) % (2 * np.pi) - np.pi
        prev = cur
    return max_tilt, abs(np.degrees(yaw))


# CoM comparison (training vs hydroelastic): CoM offsets across the push as fractions of the
# largest sampled offset, and the pushes (speed [m/s], command duration [s]).
COM_FRACTIONS = (1.0, 0.5)
COM_PUSHES = {"poke": (0.3, 0.5), "strike": (1.0, 0.1)}
COM_START = (-0.3, 0.0)  # object start (x, y) [m]: room for the slide on the table
# The hydroelastic reference of the CoM comparison runs at this step [s], much finer than the
# hifi scene's 2 ms: at 2 ms its lagged friction over-brakes a struck puck's spin (9 rad/s where a
# rigid Coulomb impact gives 14-15), and a strike's yaw keeps moving as the step shrinks (puck,
# CoM 28 mm: 305 / 410 / 432 / 447 / 452 deg at 1 / 0.5 / 0.25 / 0.125 / 0.0625 ms; pokes settle
# by 0.25 ms, 176 deg). 0.0625 ms is within a few degrees of convergence for the puck's four
# cases; the box's 35 mm strike still moves 23 deg from 0.125 to 0.0625 ms (docs/PHYSICS.md).
COM_REFERENCE_TIME_STEP = 1.0 / 16000.0


def push_to_rest(sim, com_y, speed, duration, max_time=3.0, *, pusher_y=0.0, mass=0.1, gap=0.02):
    """A push along +x at `speed` [m/s] held `duration` [s] (then the pusher stops), the CoM at
    (0, com_y), the pusher starting `gap` [m] behind the object at lateral offset `pusher_y` [m]
    (0: centred), the object `mass` [kg] with mu 0.2; returns (yaw turned [deg], final (x, y)
    [m], max tilt [deg]) once the object rests (or after max_time [s])."""
    pset = property_set(sim.task)
    half = get_task(sim.task).object.half_extent
    props = _props(pset, com_y=com_y, mass=mass, dynamic_friction=0.2, static_friction=0.2)
    sim.reset(props, (*COM_START, 0.0), (COM_START[0] - (half + layout.PUSHER_RADIUS + gap), pusher_y))
    sim.command((speed, 0.0))
    dt, t, yaw, tilt = 1.0 / 24.0, 0.0, 0.0, 0.0
    prev = sim.object_pose()[2]
    while t < max_time:
        sim.advance(dt)
        t += dt
        if t >= duration - 1e-9:
            sim.command((0.0, 0.0))
        cur = sim.object_pose()[2]
        yaw += (cur - prev + np.pi) % (2 * np.pi) - np.pi
        prev = cur
        tilt = max(tilt, sim.object_tilt_deg())
        v = sim.object_velocity()
        if t > duration + 0.1 and np.hypot(v[0], v[1]) < 1e-3 and abs(v[2]) < 1e-2:
            break
    return float(np.degrees(yaw)), sim.object_pose()[:2].copy(), tilt


def com_pushes(sim):
    """push_to_rest for every COM_FRACTIONS x COM_PUSHES case: {"<push>/<com_y mm>": (yaw,
    (x, y), tilt)}."""
    pset = property_set(sim.task)
    com_max = pset.high[pset.index("com_y")]
    out = {}
    for frac in COM_FRACTIONS:
        for name, (speed, duration) in COM_PUSHES.items():
            out[f"{name}/{1000 * frac * com_max:.0f}mm"] = push_to_rest(sim, frac * com_max, speed, duration)
    return out


SPIN_RATE = 20.0  # [rad/s] about the CoM, for friction_radius_about_com
SPIN_WINDOW = 0.05  # [s] the spin-down measured


def friction_radius_about_com(sim, com_y):
    """The lever arm [m] at which the table's friction resists a spin about the CoM: the object
    (CoM at (0, com_y), mass 0.1 kg, mu_d 0.2) rests 0.1 s, is set spinning at SPIN_RATE about
    its CoM, and the friction torque from its spin-down over SPIN_WINDOW, over mu_d m g, is the
    radius. A uniform disc of radius R gives 2R/3 with the CoM centred; when the contact loads
    follow the CoM the radius shrinks as the CoM moves out (the load gathers around it), and
    when they do not (planar joints: the feet share the weight equally) it grows. It is what
    turns an off-centre object under a centred push (docs/PHYSICS.md)."""
    pset = property_set(sim.task)
    mu = 0.2
    props = _props(pset, com_y=com_y, mass=0.1, dynamic_friction=mu, static_friction=mu)
    sim.reset(props, (*COM_START, 0.0), (COM_START[0] - 0.3, 0.0))
    sim.command((0.0, 0.0))
    sim.advance(0.1)
    # Spin about the CoM: the body origin, com_y away from it along -y, moves at w x (origin - com).
    sim.slot.set_object_velocity((SPIN_RATE * com_y, 0.0, SPIN_RATE))
    sim.advance(SPIN_WINDOW)
    decel = (SPIN_RATE - sim.object_velocity()[2]) / SPIN_WINDOW  # [rad/s^2]
    return float(object_unit_inertia(sim.task).get_moments()[2] * decel / (mu * layout.GRAVITY))


def friction_radii(sim):
    """friction_radius_about_com at every COM_FRACTIONS offset and none: {"<com_y mm>": [m]}."""
    pset = property_set(sim.task)
    com_max = pset.high[pset.index("com_y")]
    return {
        f"{1000 * f * com_max:.0f}mm": friction_radius_about_com(sim, f * com_max)
        for f in (0.0, *COM_FRACTIONS)
    }


def compare_com(training, reference):
    """Training vs reference com_pushes: the worst |yaw difference| [deg] and final-position
    distance [m], and the per-case numbers."""
    cases = {}
    for key, (yaw, xy, _) in training.items():
        ref_yaw, ref_xy, _ = reference[key]
        cases[key] = {
            "turn_deg": yaw,
            "reference_turn_deg": ref_yaw,
            "position_error_m": float(np.hypot(*(xy - ref_xy))),
        }
    return {
        "com_turn_max_abs_error_deg": max(
            abs(c["turn_deg"] - c["reference_turn_deg"]) for c in cases.values()
        ),
        "com_final_position_max_error_m": max(c["position_error_m"] for c in cases.values()),
        "com_cases": cases,
    }


def check_scene(task, fidelity, object_joint="planar", time_step=None, object_feet="rings"):
    """Every single-scene check; `object_joint`, `time_step` [s] (None: the scene's default) and
    `object_feet` apply to the training scene only."""
    kwargs = (
        dict(object_joint=object_joint, time_step=time_step, object_feet=object_feet)
        if fidelity == "training"
        else {}
    )
    sim = SceneSim(task, fidelity, **kwargs)
    pset = property_set(task)
    speed = max(IMPACT_SPEEDS[task])
    tilt_offset, turn_offset = strike_tilt_and_turn(sim, pset.high[pset.index("com_y")], speed)
    tilt_centred, turn_centred = strike_tilt_and_turn(sim, 0.0, speed)
    tilt = max(tilt_offset, tilt_centred)
    restitution = check_restitution(sim)
    friction_rel, slide_abs, slide_errors = check_friction(sim)
    pushes = com_pushes(sim)
    radii = friction_radii(sim)
    return {
        "friction_max_rel_error": friction_rel,
        "slide_max_abs_error_m": slide_abs,
        "slide_error_m_by_mu_speed": slide_errors,
        "restitution_max_abs_error": max(restitution.values()),
        "restitution_abs_error_by_level": restitution,
        "max_tilt_deg": max(tilt, *(p[2] for p in pushes.values())),
        "com_offset_turn_deg": turn_offset,
        "com_centred_turn_deg": turn_centred,
        "restitution_range_realisable": list(sim.restitution_map.e_range),
        "restitution_range_sampled": [
            float(pset.low[pset.index("restitution")]),
            float(pset.high[pset.index("restitution")]),
        ],
        "time_step_s": sim.time_step,
        "object_joint": "free" if sim.slot.free else "planar",
        "object_feet": object_feet if fidelity == "training" else None,
        "com_pushes": pushes,
        "friction_radius_about_com_m": radii,
    }


def check_physics(
    tasks=tuple(TASKS),
    fidelities=("training", "hifi"),
    progress=None,
    object_joint="planar",
    time_step=None,
    physics=None,
    object_feet="rings",
):
    """Every check in every scene; `object_joint` ("planar" or "free"), `time_step` [s] (None:
    1/72 s) and `object_feet` ("rings" or "area") select the training scene, or `physics`
    {task: (object_joint, time_step, object_feet)} per task.
    The CoM comparison (training vs the hydroelastic scene at COM_REFERENCE_TIME_STEP) needs
    both fidelities. The summary's `physics` says which training scene each task got."""
    physics = {task: (physics or {}).get(task, (object_joint, time_step, object_feet)) for task in tasks}
    scenes = {}
    for task in tasks:
        for fidelity in fidelities:
            if progress:
                progress(f"checking {task}/{fidelity}")
            scenes[f"{task}/{fidelity}"] = check_scene(task, fidelity, *physics[task])
        if {"training", "hifi"} <= set(fidelities):
            if progress:
                progress(
                    f"checking {task}: CoM pushes, hydroelastic reference at {COM_REFERENCE_TIME_STEP} s"
                )
            reference_sim = SceneSim(task, "hifi", time_step=COM_REFERENCE_TIME_STEP)
            reference = com_pushes(reference_sim)
            train = scenes[f"{task}/training"]
            train.update(compare_com(train["com_pushes"], reference))
            ref_radii = friction_radii(reference_sim)
            train["reference_friction_radius_about_com_m"] = ref_radii
            train["com_friction_radius_max_rel_error"] = max(
                abs(train["friction_radius_about_com_m"][k] - r) / r for k, r in ref_radii.items()
            )
            train["com_reference_time_step_s"] = COM_REFERENCE_TIME_STEP
    for s in scenes.values():
        s["com_pushes"] = {
            k: {"turn_deg": y, "final_xy_m": list(map(float, xy)), "max_tilt_deg": t}
            for k, (y, xy, t) in s["com_pushes"].items()
        }
    compared = [s for s in scenes.values() if "com_turn_max_abs_error_deg" in s]
    joints = [joint for joint, _, _ in physics.values()]
    summary = {
        "friction_max_rel_error": max(s["friction_max_rel_error"] for s in scenes.values()),
        "slide_max_abs_error_m": max(s["slide_max_abs_error_m"] for s in scenes.values()),
        "com_turn_max_abs_error_deg": max((s["com_turn_max_abs_error_deg"] for s in compared), default=None),
        "com_final_position_max_error_m": max(
            (s["com_final_position_max_error_m"] for s in compared), default=None
        ),
        "com_friction_radius_max_rel_error": max(
            (s["com_friction_radius_max_rel_error"] for s in compared), default=None
        ),
        "object_joint": joints[0] if len(set(joints)) == 1 else "mixed",
        "physics": {
            t: {"object_joint": j, "time_step_s": h, "object_feet": f} for t, (j, h, f) in physics.items()
        },
        "restitution_max_abs_error": max(s["restitution_max_abs_error"] for s in scenes.values()),
        "max_tilt_deg": max(s["max_tilt_deg"] for s in scenes.values()),
    }
    summary["passed"] = bool(
        summary["friction_max_rel_error"] <= 0.05
        and summary["restitution_max_abs_error"] <= RESTITUTION_MAX_ABS_ERROR
        and summary["max_tilt_deg"] < MAX_TILT_DEG
        and all(s["com_offset_turn_deg"] > s["com_centred_turn_deg"] + 1.0 for s in scenes.values())
    )
    summary["scenes"] = scenes
    return summary
