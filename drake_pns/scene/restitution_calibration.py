"""How the restitution calibration map is measured (`pns calibrate`).

Drake's point and hydroelastic contact take a Hunt-Crossley dissipation d [s/m]; the normal
coefficient of restitution e it produces depends on d, the time step, the stiffness, the impact
speed and the mass. We measure e(d) for each scene with the impact the task uses (a
velocity-commanded pusher striking a resting object, e = -(relative normal velocity after
separation) / (relative normal velocity before contact)) over the task's strike speeds, masses
and three impact phases, take the middle of the spread at each d (minimax), and invert the
monotone map. The realisable range of e is what the map covers; `pns check-physics` reports it
and the worst error over the speed/mass/phase grid.
"""

import json

import numpy as np

from drake_pns import layout
from drake_pns.scene.restitution import (
    CALIBRATION_FILE,
    MAX_ABS_ERROR,
    CalibrationError,
    RestitutionMap,
    save_restitution_maps,
    scene_key,
)
from drake_pns.scene.sim import SceneSim
from drake_pns.tasks import TASKS, get_task

# Below d ~ 3-6 s/m the measured e depends strongly on speed at coarse time steps (impacts can
# even gain energy); the map keeps only the dissipations within MAX_ABS_ERROR (restitution.py),
# so the low end of the grid counts only where the scene's time step makes it accurate.
# The hydroelastic scene at 2 ms is well behaved down to d = 0.
DISSIPATION_GRIDS = {
    "training": (
        2.0,
        3.0,
        4.0,
        5.0,
        6.5,
        8.0,
        9.0,
        10.0,
        11.5,
        13.0,
        15.0,
        17.0,
        20.0,
        25.0,
        40.0,
        70.0,
        120.0,
    ),
    "hifi": (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0, 13.0, 17.0, 25.0, 40.0, 70.0, 120.0),
}  # [s/m]
CARRY_TIME = 0.15  # still in contact this long after touching: the object is carried, e = 0 [s]
# Impact speeds each task uses [m/s]: Striking strikes at 0.5-1.2 m/s (layout.py); Edge
# Pushing pushes at up to max_pusher_speed = 0.6 m/s.
IMPACT_SPEEDS = {"striking": (0.5, 0.85, 1.2), "edge_pushing": (0.2, 0.4, 0.6)}
MASSES = (0.02, 0.26, 0.5)  # [kg], the paper's range ends and middle
# Start gaps between pusher and object [m]: at a coarse time step e depends on where in the step
# the impact falls, so every speed is measured at three impact phases.
APPROACH_GAPS = (0.005, 0.011, 0.017)


def _gap(sim):
    """Distance between the pusher's surface and the object's near side along x [m]."""
    ox = sim.object_pose()[0]
    px = sim.pusher_xy()[0]
    half = get_task(sim.task).object.half_extent
    return (ox - half) - (px + layout.PUSHER_RADIUS)


def measure_restitution(sim, properties, speed, *, approach=0.01, max_time=0.5):
    """Strike the resting object along +x at `speed` [m/s]; returns the measured e."""
    half = get_task(sim.task).object.half_extent
    sim.reset(properties, (0.0, 0.0, 0.0), (-(half + layout.PUSHER_RADIUS + approach), 0.0))
    sim.command((speed, 0.0))
    h = sim.time_step
    v_before = None
    prev_rel = None
    touching = False
    t_touch = None
    for _ in range(int(max_time / h)):
        sim.advance(h)
        rel = sim.object_velocity()[0] - sim.pusher_velocity()[0]
        gap = _gap(sim)
        if not touching and gap <= 0.0:
            touching = True
            t_touch = sim.context.get_time()
            v_before = prev_rel if prev_rel is not None else rel
        elif touching and gap > 0.0:
            return -rel / v_before
        elif touching and sim.context.get_time() - t_touch > CARRY_TIME:
            return 0.0
        prev_rel = rel
    raise CalibrationError(f"no separation within {max_time} s at {speed} m/s")


def calibrate(sim, pset, *, dissipations=None, speeds=None, masses=MASSES):
    """Measure e over (d, speed, mass, gap); returns (RestitutionMap, table e[d, speed, mass, gap])."""
    speeds = IMPACT_SPEEDS[sim.task] if speeds is None else speeds
    dissipations = DISSIPATION_GRIDS[sim.fidelity] if dissipations is None else dissipations
    base = pset.nominal()
    table = np.zeros((len(dissipations), len(speeds), len(masses), len(APPROACH_GAPS)))
    for i, d in enumerate(dissipations):
        for j, v in enumerate(speeds):
            for k, m in enumerate(masses):
                for a, gap in enumerate(APPROACH_GAPS):
                    props = base.copy()
                    props[pset.index("mass")] = m
                    props[pset.index("restitution")] = pset.low[pset.index("restitution")]
                    sim.restitution_map = _FixedDissipation(d)
                    table[i, j, k, a] = measure_restitution(sim, props, v, approach=gap)
    # The map takes, at each d, the middle of the measured spread (minimax: it minimises the
    # worst error over speeds, masses and impact phases), made non-increasing in d so it inverts.
    lo, hi = table.min(axis=(1, 2, 3)), table.max(axis=(1, 2, 3))
    centre = 0.5 * (lo + hi)
    mono = np.minimum.accumulate(np.clip(centre, 0.0, None))
    error = np.abs(table - mono[:, None, None, None]).max(axis=(1, 2, 3))
    keep = error <= MAX_ABS_ERROR
    if not keep.any():
        raise CalibrationError(f"no dissipation realises any restitution within {MAX_ABS_ERROR}")
    dissipations, mono, error = np.asarray(dissipations)[keep], mono[keep], error[keep]
    meta = {
        "time_step_s": sim.time_step,
        "speeds_m_per_s": list(speeds),
        "masses_kg": list(masses),
        "max_abs_error_per_d": error.round(4).tolist(),
    }
    return RestitutionMap(list(map(float, dissipations)), list(map(float, mono)), meta), table


class _FixedDissipation:
    """A map that ignores e and sets one dissipation (used while calibrating)."""

    def __init__(self, d):
        self.d = d

    def dissipation(self, e):
        return self.d


def calibrate_all(
    tasks=tuple(TASKS),
    fidelities=("training", "hifi"),
    progress=print,
    *,
    object_joint="planar",
    time_step=None,
    object_feet="rings",
):
    """Calibrate every scene and write models/calibration/restitution.json, keeping the
    entries of scenes not calibrated now. `object_joint`, `time_step` [s] and `object_feet`
    select the training scene's variant (its own key, restitution.scene_key); the hifi scene
    has one."""
    maps = {}
    if CALIBRATION_FILE.is_file():  # keep the scenes not re-calibrated now
        for key, entry in json.loads(CALIBRATION_FILE.read_text()).items():
            maps[key] = RestitutionMap(entry["dissipations"], entry["restitutions"], entry.get("meta", {}))
    for task in tasks:
        for fidelity in fidelities:
            variant = (
                {"object_joint": object_joint, "time_step": time_step, "object_feet": object_feet}
                if fidelity == "training"
                else {}
            )
            sim = SceneSim(task, fidelity, restitution_map=_FixedDissipation(0.0), **variant)
            key = scene_key(task, fidelity, object_joint, sim.time_step, object_feet)
            maps[key], _ = calibrate(sim, get_task(task).property_set)
            maps[key].meta["object_joint"] = object_joint if fidelity == "training" else "free"
            if fidelity == "training" and object_feet != "rings":
                maps[key].meta["object_feet"] = object_feet
            lo, hi = maps[key].e_range
            progress(f"calibrated {key}: e in [{lo:.3f}, {hi:.3f}]")
    save_restitution_maps(maps)
    return maps
