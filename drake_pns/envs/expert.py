"""Privileged experts, the task policies' warm starts (ours; docs/DESIGN.md): the strike expert
of Striking and the Edge strike expert of Edge Pushing (`EdgeStrikeExpert`, below, which lines
up as the CoM-line push expert `EdgePushExpert` does).

numpy only at import (the calibration imports the Drake environment when it runs). The expert
reads what the privileged task policy reads, the noisy observation [puck x, y, yaw, pusher x, y],
the true properties (physical units) and the goal, and strikes once:

1. **line up**: drive the pusher (P-control, at most APPROACH_SPEED) to the point STRIKE_GAP
   behind the puck on the line from the puck to the aim point, until it has been there
   SETTLE_STEPS steps;
2. **strike**: drive along that line at a constant speed v, closed on the observed pusher: the
   command stays on while the pusher, one more control step at v and the arm's stopping
   distance v STOP_LEAD_S + v^2 / (2 STOP_DECEL) further, stays short of STRIKE_STOP_X; then
3. **stop** and stay: the puck slides free and decelerates by its dynamic friction.

The run-up (STRIKE_GAP), the settling and the closed-loop stop are for an arm that lags
its command (`EnvConfig.arm_response`): with a 1 cm run-up, an approach at full speed into the
line-up point and a strike timed on the commanded speed, the lagging pusher hit the puck during
the line-up and stopped its strike a step or two early, several centimetres short of
STRIKE_STOP_X (docs/EXPERIMENTS.md, session 6).

The speed comes from a slide model fitted on Drake rollouts (`calibrate_slide_model`): the puck
slides d = k v^2 / (2 mu_d g) from where the pusher releases it, with the factor k a linear
function of `slide_features` (friction, restitution, mass, the CoM offset along and across the
strike, the speed and how far the puck was carried). An off-centre CoM makes the sliding puck
spin and drift sideways by about `drift[0] w + drift[1] w d` (w: the world CoM offset across
the strike [m]); the expert aims that far to the other side of the target.
"""

import math
from dataclasses import dataclass

import numpy as np

from drake_pns import layout
from drake_pns.tasks import STRIKING, get_task

STRIKE_STOP_X = 0.14
"""Pusher x where the strike stops [m] (the workspace ends at 0.15 m)."""
STRIKE_GAP = 0.03
"""Gap between the pusher and the puck at the line-up point [m]: the run-up in which the lagging
arm reaches the strike speed (about 3 cm at its measured 17-20 m/s^2 to 1 m/s)."""
MIN_CARRY = 0.01
"""The strike carries the puck at least this far past first contact [m]."""
ALIGN_TOLERANCE = 0.006
"""The strike starts when the pusher is this close to the line-up point [m] (observed)..."""
SETTLE_STEPS = 1
"""...for this many consecutive steps. 2 let the lagging tip come to rest first (the expert's
own success is the same within noise) but its policy clone could not tell the waiting from
the striking and hovered there: held-out 0.515 against 0.73 (docs/EXPERIMENTS.md, session 6)."""
APPROACH_SPEED = 0.6
"""Largest line-up speed [m/s]."""
APPROACH_GAIN = 12.0
"""Line-up P gain [1/s]."""
STOP_LEAD_S = 0.02
"""The arm's delay in the strike's stopping distance [s] (measured 12-15 ms, arm_response.json)."""
STOP_DECEL = 15.0
"""The arm's braking in the strike's stopping distance [m/s^2] (measured 16-20)."""


def stopping_distance(v):
    """How far the pusher goes after a strike at v [m/s] is commanded to stop [m]."""
    return v * STOP_LEAD_S + v * v / (2.0 * STOP_DECEL)


def final_speed(room, speed, dt):
    """The command u [m/s] for a last step `dt` [s] from `speed` [m/s] that leaves the pusher at
    rest within `room` [m]: (speed + u) dt / 2 + stopping_distance(u) = room (0 when none fits)."""
    c = speed * dt / 2.0 - room
    if c >= 0.0:
        return 0.0
    a, b = 1.0 / (2.0 * STOP_DECEL), STOP_LEAD_S + dt / 2.0
    return (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


def room_speed(travel, dt):
    """The largest strike speed [m/s] for which one control step `dt` [s] at it and the stopping
    distance fit in `travel` [m]: v dt + stopping_distance(v) = travel."""
    b = dt + STOP_LEAD_S
    return STOP_DECEL * (-b + math.sqrt(b * b + 2.0 * max(travel, 0.0) / STOP_DECEL))


CONTACT = STRIKING.object.half_extent + layout.PUSHER_RADIUS
"""Pusher-to-puck centre distance at contact [m] (as envs.scripted's probe reach)."""
FEATURE_NAMES = (
    "1",
    "mu_d",
    "e",
    "mass",
    "com_along",
    "|com_across|",
    "com_across^2",
    "v",
    "carry",
    "1/carry",
)

ALIGN, STRIKE, STOP = 0, 1, 2


def slide_features(mu, e, mass, com_along, com_across, v, carry):
    """The slide factor's regressors (FEATURE_NAMES), each argument (n,) -> (n, 10)."""
    mu, e, mass, com_along, com_across, v, carry = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (mu, e, mass, com_along, com_across, v, carry))
    )
    return np.stack(
        [
            np.ones_like(mu),
            mu,
            e,
            mass,
            com_along,
            np.abs(com_across),
            com_across**2,
            v,
            carry,
            1.0 / np.maximum(carry, 0.005),
        ],
        axis=-1,
    )


@dataclass(frozen=True)
class SlideModel:
    """k = k_coef . slide_features (dimensionless), lateral drift = drift[0] w + drift[1] w d [m]."""

    k_coef: tuple = (0.7,) + (0.0,) * 9
    """Default: k = 0.7, the mean factor measured on nominal strikes (before any calibration)."""
    drift: tuple = (0.0, 0.0)

    def factor(self, features):
        return np.maximum(features @ np.asarray(self.k_coef), 0.2)

    def to_dict(self):
        return {"k_coef": list(self.k_coef), "drift": list(self.drift), "features": list(FEATURE_NAMES)}

    @classmethod
    def from_dict(cls, d):
        if list(d.get("features", FEATURE_NAMES)) != list(FEATURE_NAMES) or len(d["k_coef"]) != len(
            FEATURE_NAMES
        ):
            raise ValueError(f"slide model features {d.get('features')} do not match {list(FEATURE_NAMES)}")
        return cls(k_coef=tuple(float(c) for c in d["k_coef"]), drift=tuple(float(c) for c in d["drift"]))


def strike_record(mu, e, mass, com_along, com_across, v, carry, direction):
    """What an expert's `record[i]` holds for one strike: the slide features' arguments and the
    strike direction, which `calibrate_slide_model` pairs with the slide it measures."""
    return {
        "mu": mu,
        "e": e,
        "mass": mass,
        "com_along": com_along,
        "com_across": com_across,
        "v": v,
        "carry": carry,
        "direction": np.array(direction, dtype=float),
    }


def fit_slide_model(samples):
    """Least squares on calibration samples (dict of arrays: mu, e, mass, com_along, com_across,
    v, carry, slide, lateral; from `calibrate_slide_model`). Samples whose pusher never carried
    the puck (carry < 5 mm) are left out of the speed fit."""
    s = {k: np.asarray(v, dtype=float) for k, v in samples.items()}
    ok = (s["carry"] > 0.005) & (s["v"] > 0.05)
    k = s["slide"] * 2.0 * s["mu"] * layout.GRAVITY / np.maximum(s["v"], 1e-3) ** 2
    A = slide_features(s["mu"], s["e"], s["mass"], s["com_along"], s["com_across"], s["v"], s["carry"])[ok]
    k_coef = np.linalg.lstsq(A, k[ok], rcond=None)[0]
    B = np.stack([s["com_across"], s["com_across"] * s["slide"]], axis=1)
    drift = np.linalg.lstsq(B, s["lateral"], rcond=None)[0]
    model = SlideModel(tuple(float(c) for c in k_coef), tuple(float(c) for c in drift))
    return model, {
        "samples": int(ok.sum()),
        "k_mean": float(np.mean(k[ok])),
        "k_residual_sd": float(np.std(k[ok] - A @ k_coef)),
        "lateral_residual_sd_m": float(np.std(s["lateral"] - B @ drift)),
    }


class StrikeExpert:
    """The batched expert: `reset(mask)` where episodes start, then `__call__(obs, props, goal)`
    -> normalised actions (n, 2) every step. obs (n, 5), props (n, P) physical, goal (n, 2).
    `speed_scale` (n,) multiplies the slide factor (1 = the model; the calibration varies it)."""

    def __init__(self, num_envs, model=SlideModel(), task="striking"):
        if get_task(task) is not STRIKING:
            raise ValueError(f"the strike expert is for 'striking', not {task!r}")
        self.model = model
        self.pset = STRIKING.property_set
        self.max_speed = STRIKING.layout.max_pusher_speed
        self.dt = STRIKING.control_dt
        self.phase = np.zeros(num_envs, dtype=int)
        self.direction = np.zeros((num_envs, 2))
        self.speed = np.zeros(num_envs)
        self.travel = np.zeros(num_envs)  # the strike's planned travel along its direction [m]
        self.start = np.zeros((num_envs, 2))
        self.settled = np.zeros(num_envs, dtype=int)
        self.done = np.zeros(num_envs)  # strike progress along its direction at the last step [m]
        self.steps = np.zeros(num_envs, dtype=int)  # strike steps so far
        self.speed_scale = np.ones(num_envs)
        self.record = [dict() for _ in range(num_envs)]  # per strike: what the calibration needs
        self._idx = {
            n: self.pset.index(n) for n in ("dynamic_friction", "restitution", "mass", "com_x", "com_y")
        }

    def reset(self, mask=None):
        mask = np.ones(self.phase.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.phase[mask] = ALIGN
        self.settled[mask] = 0
        for i in np.flatnonzero(mask):
            self.record[i] = {}

    def __call__(self, obs, props, goal):
        obs, props, goal = (np.asarray(x, dtype=float) for x in (obs, props, goal))
        actions = np.zeros((obs.shape[0], 2))
        for i in range(obs.shape[0]):
            actions[i] = self._one(i, obs[i], props[i], goal[i])
        return actions

    def _one(self, i, obs, props, goal):
        puck, pusher, yaw = obs[0:2], obs[3:5], obs[2]
        if self.phase[i] == ALIGN:
            c, s = math.cos(yaw), math.sin(yaw)
            cx, cy = props[self._idx["com_x"]], props[self._idx["com_y"]]
            wx, wy = c * cx - s * cy, s * cx + c * cy  # world CoM offset [m]
            a0 = goal - puck
            dist0 = max(float(np.linalg.norm(a0)), 1e-6)
            a0 = a0 / dist0
            n0 = np.array([-a0[1], a0[0]])
            across, along = wx * n0[0] + wy * n0[1], wx * a0[0] + wy * a0[1]
            drift = self.model.drift[0] * across + self.model.drift[1] * across * dist0
            aim = goal - drift * n0
            a = aim - puck
            a = a / max(float(np.linalg.norm(a)), 1e-6)
            to_lineup = puck - a * (CONTACT + STRIKE_GAP) - pusher
            dist = float(np.linalg.norm(to_lineup))
            self.settled[i] = self.settled[i] + 1 if dist < ALIGN_TOLERANCE else 0
            if self.settled[i] < SETTLE_STEPS:
                v = APPROACH_GAIN * to_lineup
                n = float(np.linalg.norm(v))
                return (v * (APPROACH_SPEED / n) if n > APPROACH_SPEED else v) / self.max_speed
            travel = max((STRIKE_STOP_X - pusher[0]) / max(a[0], 1e-3), STRIKE_GAP + MIN_CARRY)
            carry = travel - STRIKE_GAP
            release = pusher + a * (travel + CONTACT)
            slide = float(np.linalg.norm(aim - release))
            mu, e, m = (props[self._idx[n]] for n in ("dynamic_friction", "restitution", "mass"))
            v_max = min(self.max_speed, room_speed(travel, self.dt))
            v = 0.5
            for _ in range(6):  # k depends (weakly) on v: fixed-point iteration
                k = self.model.factor(slide_features(mu, e, m, along, across, v, carry)) * self.speed_scale[i]
                v = min(v_max, math.sqrt(2.0 * mu * layout.GRAVITY * slide / max(float(k), 0.05)))
            self.phase[i], self.direction[i], self.speed[i], self.travel[i] = STRIKE, a, v, travel
            self.start[i], self.done[i], self.steps[i] = pusher, 0.0, 0
            self.record[i] = strike_record(mu, e, m, along, across, v, carry, a)
        if self.phase[i] == STRIKE:
            v = self.speed[i]
            done = float((pusher - self.start[i]) @ self.direction[i])
            # the pusher's speed over the next step: the observed one, raised by the arm's
            # acceleration, at most v (the observed speed is 0 on the strike's first step)
            seen = 0.0 if self.steps[i] == 0 else (done - self.done[i]) / self.dt
            ahead = min(v, max(seen, 0.0) + STOP_DECEL * self.dt)
            self.done[i], self.steps[i] = done, self.steps[i] + 1
            # on while one more step and the stopping distance keep the pusher short of the
            # planned travel (v <= room_speed(travel) lets the first step always drive)
            if done + ahead * self.dt + stopping_distance(ahead) <= self.travel[i]:
                return self.direction[i] * v / self.max_speed
            # the last step: the command the pusher can slow to within the room left (the puck,
            # which the braking pusher releases, keeps the speed it had)
            self.phase[i] = STOP
            last = final_speed(self.travel[i] - done, ahead, self.dt)
            if last > 0.0:
                return self.direction[i] * min(last, v) / self.max_speed
        return np.zeros(2)


def calibrate_slide_model(
    env_config,
    *,
    rounds=((600, 0.5, 1.4), (600, 0.85, 1.15)),
    seed=0,
    model=SlideModel(),
    progress=None,
    expert=None,
):
    """Fit the slide model on Drake rollouts of the training environment (`env_config`, one
    environment in this process, true state measured). Each round runs `episodes` strikes with
    the current model, the slide factor scaled by U[lo, hi] per episode so the speeds bracket
    the right one, and refits on that round's samples. `expert`: a callable (n, model) -> the
    expert (default StrikeExpert; EdgeStrikeExpert for Edge Pushing). Returns (model, report).
    20-50 s a round on this machine."""
    from drake_pns.envs.drake_env import ManipulationEnv

    make = expert or (lambda n, m: StrikeExpert(n, m, task=env_config.task))
    env = ManipulationEnv(env_config)
    rng = np.random.default_rng(seed)
    report = {"rounds": []}
    for episodes, lo, hi in rounds:
        expert = make(1, model)
        samples = {
            k: [] for k in ("mu", "e", "mass", "com_along", "com_across", "v", "carry", "slide", "lateral")
        }
        successes = env_steps = 0
        for _ in range(episodes):
            obs = env.reset(rng)
            expert.reset()
            expert.speed_scale[0] = rng.uniform(lo, hi)
            released = None
            for _ in range(env.horizon_steps):
                phase = expert.phase[0]
                result = env.step(expert(obs[None], env.properties[None], env.target[None])[0])
                obs = result.obs
                env_steps += 1
                if phase == STRIKE and expert.phase[0] == STOP:
                    released = np.array(env.sim.object_pose()[:2])
                if result.terminated or result.truncated:
                    break
            successes += int(result.success)
            rec = expert.record[0]
            if released is None or not rec:
                continue
            a = rec["direction"]
            moved = np.array(env.sim.object_pose()[:2]) - released
            for k in ("mu", "e", "mass", "com_along", "com_across", "v", "carry"):
                samples[k].append(rec[k])
            samples["slide"].append(float(moved @ a))
            samples["lateral"].append(float(moved @ np.array([-a[1], a[0]])))
        model, fit = fit_slide_model(samples)
        report["rounds"].append(
            {
                "episodes": episodes,
                "speed_scale": [lo, hi],
                "success_rate": successes / episodes,
                "env_steps": env_steps,
                **fit,
            }
        )
        if progress:
            progress(report["rounds"][-1])
    report["model"] = model.to_dict()
    return model, report


PUSH_MAX_SPEED = 0.3
"""The push expert's largest push speed [m/s]."""
PUSH_DECEL_FRACTION = 0.5
"""The push slows at this fraction of mu_d g: the table alone would brake the box harder, so it
stays on the pusher and rests where the pusher stops."""
PUSH_LATERAL_GAIN = 6.0
"""[1/s] on the pusher's distance from the line through the CoM."""
PUSH_LINE_UP_GAP = 0.02
"""[m] between the pusher and the box at the line-up point."""
PUSH_HOLD_DISTANCE = 0.1
"""[m] the push direction is held over the last this far: observation noise turns it near the goal."""
PUSH_LOST_LATERAL = 0.03
"""[m] off the line through the CoM: the box has turned away, line up again."""
PUSH_APPROACH_SPEED = 0.3
"""Largest line-up speed [m/s]."""
PUSH_APPROACH_GAIN = 8.0
"""Line-up P gain [1/s]."""
LINE_UP, PUSH, PUSHED = 0, 1, 2


def _rot(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


class EdgePushExpert:
    """The batched Edge Pushing expert: `reset(mask)` where episodes start, then
    `__call__(obs, props, goal)` -> normalised actions (n, 2); obs (n, 5) [box x, y, yaw, pusher
    x, y] (noisy, as the policy reads it), props (n, P) physical, goal (n, 2).

    It lines the pusher up behind the box on the line from the box's CoM (world, from the true
    com_x / com_y and the observed yaw) to where the CoM must rest for the box's centre to be on
    the goal, pushes along it at most PUSH_MAX_SPEED with a lateral P term that keeps the pusher
    on the line, and slows at PUSH_DECEL_FRACTION x mu_d g. A push through the CoM does not turn
    the box, where a push at its centre turns an off-centre box 86-120 deg over 30 cm (training
    and hydroelastic scene alike). When the box turns away or the pusher slips off, it steps back
    and lines up again. On Edge Pushing as it was until 2026-12-22 (the workspace reaching past
    the target) it landed 0.997 of 300 boxes, and 0.973 when told none of friction and CoM
    (docs/EXPERIMENTS.md session 16); today it is EdgeStrikeExpert's line-up."""

    def __init__(self, num_envs, task="edge_pushing"):
        from drake_pns.tasks import get_task

        self.task = get_task(task)
        if not self.task.object_can_fall or self.task.object.kind != "box":
            raise ValueError(f"the push expert is for edge_pushing, not {task!r}")
        self.half = np.array(self.task.object.size[:2], dtype=float) / 2.0
        self.max_speed = self.task.layout.max_pusher_speed
        pset = self.task.property_set
        self._idx = {n: pset.index(n) for n in ("com_x", "com_y", "dynamic_friction")}
        self.phase = np.zeros(num_envs, dtype=int)
        self.direction = np.zeros((num_envs, 2))
        self.held = np.zeros(num_envs, dtype=bool)
        self.lost = np.zeros(num_envs, dtype=bool)

    def reset(self, mask=None):
        mask = np.ones(self.phase.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.phase[mask] = LINE_UP
        self.held[mask] = False
        self.lost[mask] = False

    def __call__(self, obs, props, goal):
        obs, props, goal = (np.asarray(x, dtype=float) for x in (obs, props, goal))
        return (
            np.stack([self._one(i, obs[i], props[i], goal[i]) for i in range(obs.shape[0])]) / self.max_speed
        )

    def _one(self, i, obs, props, goal):
        box, yaw, pusher = obs[0:2], obs[2], obs[3:5]
        R = _rot(yaw)
        com = np.array([props[self._idx["com_x"]], props[self._idx["com_y"]]])
        mu = props[self._idx["dynamic_friction"]]
        c = box + R @ com  # the CoM now (world)
        end = goal + R @ com  # where the CoM rests when the centre is on the goal
        dist = float(np.linalg.norm(end - c))
        a = (end - c) / max(dist, 1e-6)
        n = np.array([-a[1], a[0]])
        back = R.T @ (-a)  # from the CoM along -a to the box's boundary, in the box frame
        reach = min(
            (math.copysign(self.half[k], back[k]) - com[k]) / back[k] for k in range(2) if abs(back[k]) > 1e-9
        )
        contact = c - a * (reach + layout.PUSHER_RADIUS)
        if self.phase[i] == LINE_UP:
            to_lineup = contact - a * PUSH_LINE_UP_GAP - pusher
            if np.linalg.norm(to_lineup) < ALIGN_TOLERANCE:
                self.phase[i] = PUSH
            elif self.lost[i] and float((pusher - c) @ a) > -(reach + layout.PUSHER_RADIUS + 0.005):
                # beside or ahead of the box: step back and sideways first, not through it
                side = np.sign(float((pusher - c) @ n)) or 1.0
                return PUSH_APPROACH_SPEED * (-a + side * n) / math.sqrt(2.0)
            else:
                self.lost[i] = False
                v = PUSH_APPROACH_GAIN * to_lineup
                return v * min(1.0, PUSH_APPROACH_SPEED / max(float(np.linalg.norm(v)), 1e-9))
        if self.phase[i] == PUSH:
            if dist > PUSH_HOLD_DISTANCE or not self.held[i]:
                self.direction[i], self.held[i] = a, True
            a = self.direction[i]
            n = np.array([-a[1], a[0]])
            along = float((end - c) @ a)
            speed = min(
                PUSH_MAX_SPEED,
                math.sqrt(2.0 * PUSH_DECEL_FRACTION * mu * layout.GRAVITY * max(along - 0.005, 0.0)),
            )
            if speed < 0.02:
                self.phase[i] = PUSHED
                return np.zeros(2)
            lateral = float((pusher - c) @ n)
            if abs(lateral) > PUSH_LOST_LATERAL or float((c - pusher) @ a) < 0.0:
                self.phase[i], self.held[i], self.lost[i] = LINE_UP, False, True
                return np.zeros(2)
            return speed * a - PUSH_LATERAL_GAIN * lateral * n
        return np.zeros(2)


EDGE_RELEASE_MARGIN = 0.005
"""[m] the Edge strike's pusher stops inside its workspace's far edge."""
EDGE_AIM_SHORT = 0.01
"""[m] the Edge strike aims its box this far short of the goal along the strike: the success
disc reaches 0.10 m behind the goal, the table's edge 0.08 m beyond it (layout.EDGE_PUSHING)."""
EDGE_MIN_SPEED = 0.1
"""[m/s] the slowest Edge strike."""


class EdgeStrikeExpert:
    """Edge Pushing with the box released short of the target ("the same setup as Striking",
    analysis/edge_slide_feasibility.py): `reset(mask)`, then `__call__(obs, props, goal)` ->
    normalised actions (n, 2), as StrikeExpert.

    It lines up behind the box on the line through its CoM as EdgePushExpert does, pushes along
    that line at one speed v (held on it by the expert's lateral term) and stops so that the
    pusher, with the arm's stopping distance, stays short of `release_x` (default: the
    workspace's far edge less EDGE_RELEASE_MARGIN); the box slides on alone. v makes the box
    slide d = k v^2 / (2 mu_d g) from where the command stops to EDGE_AIM_SHORT short of the
    goal, k from the slide model (`calibrate_slide_model(..., expert=EdgeStrikeExpert)`), times
    `speed_scale`. Phases and `record` as StrikeExpert's, so the same calibration fits it."""

    def __init__(self, num_envs, model=SlideModel(), task="edge_pushing", release_x=None):
        self.liner = EdgePushExpert(num_envs, task)
        self.task = self.liner.task
        L = self.task.layout
        self.release_x = L.pusher_workspace.x_max - EDGE_RELEASE_MARGIN if release_x is None else release_x
        self.model = model
        self.max_speed = L.max_pusher_speed
        self.dt = self.task.control_dt
        pset = self.task.property_set
        self._idx = {n: pset.index(n) for n in ("dynamic_friction", "restitution", "mass", "com_x", "com_y")}
        self.phase = np.zeros(num_envs, dtype=int)
        self.direction = np.zeros((num_envs, 2))
        self.speed = np.zeros(num_envs)
        self.speed_scale = np.ones(num_envs)
        self.record = [dict() for _ in range(num_envs)]

    def reset(self, mask=None):
        mask = np.ones(self.phase.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.liner.reset(mask)
        self.phase[mask] = ALIGN
        for i in np.flatnonzero(mask):
            self.record[i] = {}

    def __call__(self, obs, props, goal):
        obs, props, goal = (np.asarray(x, dtype=float) for x in (obs, props, goal))
        return (
            np.stack([self._one(i, obs[i], props[i], goal[i]) for i in range(obs.shape[0])]) / self.max_speed
        )

    def _stop_x(self, v):
        """Pusher x where a strike at v [m/s] has its command stopped, about [m]."""
        return self.release_x - stopping_distance(v) - 0.5 * v * self.dt

    def carry(self, v, pusher, direction):
        """How far [m] the pusher carries the box along `direction` before a strike at v [m/s]
        has its command stopped, about."""
        return max((self._stop_x(v) - pusher[0]) / max(direction[0], 0.3), 0.0)

    def strike_speed(self, i, box, pusher, goal, direction, features):
        """-> (v [m/s], carry [m]) of environment i's strike along `direction` (a unit vector):
        the speed that slides the box EDGE_AIM_SHORT short of `goal` by the slide model (the
        release point and k depend on v: fixed-point iteration). `features`: (mu_d,
        restitution, mass, CoM along, CoM across) of slide_features."""
        mu, e, m, along, across = features
        v = 0.3
        for _ in range(6):
            carry = self.carry(v, pusher, direction)
            slide = max(float((goal - box) @ direction) - carry - EDGE_AIM_SHORT, 0.0)
            k = self.model.factor(slide_features(mu, e, m, along, across, v, carry)) * self.speed_scale[i]
            v = min(
                self.max_speed,
                max(EDGE_MIN_SPEED, math.sqrt(2.0 * mu * layout.GRAVITY * slide / max(float(k), 0.05))),
            )
        return v, carry

    def _one(self, i, obs, props, goal):
        box, yaw, pusher = obs[0:2], obs[2], obs[3:5]
        com = np.array([props[self._idx["com_x"]], props[self._idx["com_y"]]])
        if self.phase[i] == ALIGN:
            v_line_up = self.liner._one(i, obs, props, goal)
            if self.liner.phase[i] != PUSH:
                return v_line_up
            a = self.liner.direction[i].copy()
            n = np.array([-a[1], a[0]])
            wcom = _rot(yaw) @ com
            along, across = float(wcom @ a), float(wcom @ n)
            mu, e, m = (props[self._idx[k]] for k in ("dynamic_friction", "restitution", "mass"))
            v, carry = self.strike_speed(i, box, pusher, goal, a, (mu, e, m, along, across))
            self.phase[i], self.direction[i], self.speed[i] = STRIKE, a, v
            self.record[i] = strike_record(mu, e, m, along, across, v, carry, a)
        if self.phase[i] == STRIKE:
            v, a = self.speed[i], self.direction[i]
            if pusher[0] + v * self.dt + stopping_distance(v) >= self.release_x:
                self.phase[i] = STOP
                return np.zeros(2)
            n = np.array([-a[1], a[0]])
            lateral = float((pusher - (box + _rot(yaw) @ com)) @ n)
            return v * a - PUSH_LATERAL_GAIN * lateral * n
        return np.zeros(2)
