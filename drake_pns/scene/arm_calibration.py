"""Measures the deployed arm's tip response to strike and poke commands (``pns calibrate arm``).

Each run starts the arm at rest with the tip at a workspace point, steps the planar velocity
command to v (held at the task's control period, as a policy's action is), holds it for a
duration, then commands zero. The arm alone (no table, no object) is simulated with the
deployed command path (iiwa.AddPlanarDiffIK) at the deployed plant time step. From the tip's
velocity along the command: ``speed_ceiling`` [m/s] (its largest value), ``acceleration``
[m/s^2] (0.8 v_peak over the 10-90 % rise time), ``delay`` [s] (the start of that ramp after the
command step), the tracking error [m] against the command path's desired tip, how far the tip
runs past the command's ideal stop, the largest per-control-step displacement error of a poke,
and the worst data-sheet ratios (joint speed, effort) and position.

The result is written with what it was measured on (model file hash, mount, base pose, time
steps, gains; see ``arm_fingerprint``): ``drake_pns.scene.arm_response`` refuses a file made for
another arm.
"""

import hashlib
from pathlib import Path

import numpy as np

from drake_pns.scene import iiwa
from drake_pns.scene.hifi import HIFI_TIME_STEP
from drake_pns.scene.iiwa_scene import DIFF_IK_PERIOD
from drake_pns.tasks import get_task

STRIKE_SPEED = 1.2  # [m/s], the Striking max_pusher_speed (each task's own: _strike_speed)
POKE_SPEED = 0.3  # [m/s]
DIRECTIONS = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}
"""Command directions (unit vectors in W) the calibration measures."""


def arm_fingerprint(task="striking", mount=None, time_step=HIFI_TIME_STEP, control_dt=DIFF_IK_PERIOD):
    """What a calibration is valid for: the arm model file's SHA-256, mount name, base pose
    (p_WBase [m], R_WBase), plant and diff-IK time steps [s], PD gains and the command path's
    limits. ``drake_pns.scene.arm_response`` compares these when it loads a file."""
    spec = get_task(task)
    mount = spec.iiwa_mounts[0] if mount is None else mount
    X = iiwa.iiwa_base_pose(spec, mount)
    sdf = Path(iiwa._package_xml()).parent / "iiwa14_pusher.sdf"
    return {
        "arm_model": sdf.name,
        "arm_model_sha256": hashlib.sha256(sdf.read_bytes()).hexdigest(),
        "task": spec.name,
        "mount": mount,
        "p_WBase": [round(float(v), 9) for v in X.translation()],
        "R_WBase": [[round(float(v), 9) for v in row] for row in X.rotation().matrix()],
        "time_step": float(time_step),
        "control_dt": float(control_dt),
        "kp": iiwa.IIWA_KP.tolist(),
        "kd": iiwa.IIWA_KD.tolist(),
        "max_tip_acceleration": float(iiwa.IIWA_MAX_TIP_ACCELERATION),
        "edge_margin": float(iiwa.IIWA_EDGE_MARGIN),
        "max_tip_lead": float(iiwa.IIWA_MAX_TIP_LEAD),
        "velocity_limit_fraction": float(iiwa.IIWA_VELOCITY_LIMIT_FRACTION),
        "joint_command_speed_fraction": float(iiwa.IIWA_JOINT_COMMAND_SPEED_FRACTION[spec.name]),
        "joint_acceleration_max": iiwa.IIWA_JOINT_ACCELERATION_MAX.tolist(),
    }


class ArmRig:
    """The arm alone with the deployed command path, one Simulator, reused across runs."""

    def __init__(self, task="striking", mount=None, time_step=HIFI_TIME_STEP, control_dt=DIFF_IK_PERIOD):
        from pydrake.all import Simulator

        spec = get_task(task)
        self.task, self.time_step = spec, float(time_step)
        self.command_dt = spec.control_dt
        self.workspace = spec.layout.pusher_workspace
        self.diagram, self.plant, self.arm, self.diffik = iiwa.BuildArmOnlyDiagram(
            iiwa.iiwa_base_pose(spec, mount),
            time_step=time_step,
            control_dt=control_dt,
            workspace=self.workspace,
            joint_command_speed_fraction=iiwa.IIWA_JOINT_COMMAND_SPEED_FRACTION[spec.name],
        )
        self.simulator = Simulator(self.diagram)
        self.root = self.simulator.get_mutable_context()
        self.plant_ctx = self.plant.GetMyContextFromRoot(self.root)
        self.tip_ctx = self.diffik.tip_pose.GetMyContextFromRoot(self.root)

    def start_angles(self, p_xy):
        """The deployed diagram's start posture for a tip at p_xy (iiwa.start_joint_angles)."""
        return iiwa.start_joint_angles(self.diffik, p_xy)

    def run(self, p_start, v_cmd, hold_s, rest_s=0.3):
        """Trace of one run: arrays t [s], v_cmd (N, 2), p_des (N, 2), p_tip (N, 3), v_tip (N, 2)
        [m/s], qdot_ratio (N,), effort_ratio (N,), sampled at every plant step."""
        self.diagram.SetDefaultContext(self.root)
        self.root.SetTime(0.0)
        self.diffik.reset(self.root, self.start_angles(p_start))
        port = self.diagram.get_input_port(0)
        v_cmd = np.asarray(v_cmd, dtype=float)
        port.FixValue(self.root, v_cmd)
        self.simulator.Initialize()
        n_steps = int(round((hold_s + rest_s) / self.time_step))
        hold_steps = int(round(hold_s / self.time_step))
        rows = []
        for k in range(1, n_steps + 1):
            if k == hold_steps + 1:
                port.FixValue(self.root, np.zeros(2))
            self.simulator.AdvanceTo(k * self.time_step)
            rows.append(self._sample(v_cmd if k <= hold_steps else np.zeros(2)))
        names = ("t", "v_cmd", "p_des", "p_tip", "v_tip", "qdot_ratio", "effort_ratio", "q_ratio")
        return {name: np.array([r[i] for r in rows]) for i, name in enumerate(names)}

    def _sample(self, v_cmd):
        ctx = self.plant_ctx
        q, v = self.plant.GetPositions(ctx), self.plant.GetVelocities(ctx)
        u = self.plant.get_net_actuation_output_port(self.arm.model_instance).Eval(ctx)
        p_des = self.diffik.tip_pose.GetOutputPort("p_WTip_desired").Eval(self.tip_ctx)[:2]
        return (
            ctx.get_time(),
            v_cmd,
            p_des.copy(),
            self.arm.tip_frame.CalcPoseInWorld(ctx).translation().copy(),
            self.arm.tip_frame.CalcSpatialVelocityInWorld(ctx).translational()[:2].copy(),
            float(np.max(np.abs(v) / iiwa.IIWA_V_MAX)),
            float(np.max(np.abs(u) / iiwa.IIWA_EFFORT_MAX)),
            float(np.max(np.where(q >= 0, q / iiwa.IIWA_Q_UPPER, q / iiwa.IIWA_Q_LOWER))),
        )


def response_of(trace, direction, p_start, hold_s, workspace=None):
    """Numbers of one run (see the module doc) along unit `direction`."""
    d = np.asarray(direction, dtype=float)
    t, s = trace["t"], trace["v_tip"] @ d
    hold = t <= hold_s + 1e-12
    v_peak = float(np.max(s[hold]))
    t10 = float(t[np.argmax(s >= 0.1 * v_peak)])
    t90 = float(t[np.argmax(s >= 0.9 * v_peak)])
    acc = 0.8 * v_peak / max(t90 - t10, 1e-9)
    v_cmd = float(np.linalg.norm(trace["v_cmd"][0]))
    p_ideal_stop = np.asarray(p_start) + d * v_cmd * hold_s
    along = (trace["p_tip"][:, :2] - p_ideal_stop) @ d
    i_end = int(np.argmax(~hold)) - 1 if np.any(~hold) else len(t) - 1
    out = {
        "command_speed": v_cmd,
        "speed_ceiling": v_peak,
        "acceleration": float(acc),
        "delay": float(max(t10 - 0.1 * v_peak / acc, 0.0)),
        "tracking_error": float(np.max(np.linalg.norm(trace["p_tip"][:, :2] - trace["p_des"], axis=1))),
        "lag_at_command_end": float(-along[i_end]),
        "overshoot_past_command_stop": float(max(np.max(along), 0.0)),
        "qdot_max_ratio": float(np.max(trace["qdot_ratio"])),
        "effort_max_ratio": float(np.max(trace["effort_ratio"])),
        "q_max_ratio": float(np.max(trace["q_ratio"])),
    }
    # speed ceiling along the run: the tip's speed after the ramp in 5 cm bins of its coordinate
    # along `direction` (the ceiling falls as the arm moves into slower configurations)
    coord = trace["p_tip"][:, :2] @ d
    ramp_done = hold & (t >= t90)
    edges = np.arange(np.min(coord[hold]), np.max(coord[hold]) + 0.05, 0.05)
    profile = []
    for lo_, hi_ in zip(edges[:-1], edges[1:]):
        sel = ramp_done & (coord >= lo_) & (coord < hi_)
        if np.any(sel):
            profile.append((float(0.5 * (lo_ + hi_)), float(np.max(s[sel]))))
    out["ceiling_profile"] = {"along": [a for a, _ in profile], "speed": [v for _, v in profile]}
    if workspace is not None:
        lo = np.array([workspace.x_min, workspace.y_min])
        hi = np.array([workspace.x_max, workspace.y_max])
        p = trace["p_tip"][:, :2]
        out["past_edge"] = float(max(np.max(p - hi), np.max(lo - p), 0.0))
    return out


def poke_step_error(trace, command_dt, time_step):
    """Largest |tip displacement over a control step - v_cmd command_dt| [m] over a run."""
    n = int(np.floor(trace["t"][-1] / command_dt + 1e-9))
    idx = [int(round(k * command_dt / time_step)) - 1 for k in range(1, n + 1)]
    p = np.r_[trace["p_tip"][:1, :2], trace["p_tip"][idx, :2]]
    v = np.array([trace["v_cmd"][int(round(k * command_dt / time_step))] for k in range(n)])
    return float(np.max(np.linalg.norm(np.diff(p, axis=0) - v * command_dt, axis=1)))


def _start_for(ws, direction, lane):
    """Start point [m] for a run along `direction` on `lane` (the cross coordinate)."""
    d = np.asarray(direction)
    if abs(d[0]) > 0:
        return (ws.x_min if d[0] > 0 else ws.x_max, lane)
    return (lane, ws.y_min if d[1] > 0 else ws.y_max)


def default_lanes(ws):
    """Lanes (cross coordinate [m]) per direction: seven y for +-x strikes, three x for +-y."""
    ys = (ws.y_min, -0.1, -0.05, 0.0, 0.05, 0.1, ws.y_max)
    cx = ws.center[0]
    xs = (cx - 0.1, cx, cx + 0.1)
    return {"+x": ys, "-x": ys, "+y": xs, "-y": xs}


STRIKE_HOLD_S = 6.0 / 24.0  # [s], six control steps: a 1.2 m/s strike commands 0.30 m of the 0.45 m
POKE_HOLD_S = 7.0 / 24.0  # [s], seven control steps


def model_error(trace, response, p_start, command_dt, time_step):
    """Largest |tip - model tip| [m] at the control steps of a run: the commands of `trace`
    replayed through scene.arm_response.ArmResponseFilter, its mean velocities integrated."""
    n = int(np.floor(trace["t"][-1] / command_dt + 1e-9))
    filt = response.filter(1, control_dt=command_dt)
    p = np.array(p_start, dtype=float)
    err = 0.0
    for k in range(n):
        v_cmd = trace["v_cmd"][int(round(k * command_dt / time_step))]  # held over step k
        p = p + command_dt * filt.step(v_cmd, p[None])[0]
        p_tip = trace["p_tip"][int(round((k + 1) * command_dt / time_step)) - 1, :2]
        err = max(err, float(np.linalg.norm(p - p_tip)))
    return err


def _strike_speed(task):
    """The fastest command [m/s] a task's policies give: its max_pusher_speed (Striking 1.2)."""
    return get_task(task).layout.max_pusher_speed


def measure_direction(rig, direction, lanes, speed=STRIKE_SPEED, hold_s=STRIKE_HOLD_S, progress=None):
    """response_of rows (plus ``lane``) of `speed` strikes along `direction` on `lanes`."""
    rows = []
    for lane in lanes:
        p0 = _start_for(rig.workspace, DIRECTIONS[direction], lane)
        v = speed * np.asarray(DIRECTIONS[direction])
        trace = rig.run(p0, v, hold_s)
        row = response_of(trace, DIRECTIONS[direction], p0, hold_s, rig.workspace)
        rows.append({"lane": float(lane), **row})
        if progress:
            progress(
                f"{direction} lane {lane:+.2f} m: ceiling {row['speed_ceiling']:.3f} m/s, "
                f"acceleration {row['acceleration']:.1f} m/s^2, delay {1000 * row['delay']:.1f} ms"
            )
    return rows


def calibrate_arm(task="striking", mount=None, lanes=None, progress=None):
    """The arm_response.json content (see the module doc and scene/arm_response.py): per
    direction and lane the 1.2 m/s strike's response, a 0.3 m/s poke on the workspace centre,
    a strike into the +x edge on the centre lane, and the worst data-sheet ratios seen."""
    from drake_pns.scene.arm_response import ARM_RESPONSE_FORMAT, ArmResponse

    rig = ArmRig(task, mount)
    ws = rig.workspace
    lanes = default_lanes(ws) if lanes is None else lanes
    speed = _strike_speed(task)
    directions = {d: measure_direction(rig, d, lanes[d], speed=speed, progress=progress) for d in DIRECTIONS}
    data = {
        "format": ARM_RESPONSE_FORMAT,
        "measured_on": arm_fingerprint(task, mount, rig.time_step, rig.diffik.control_dt),
        "command_dt": rig.command_dt,
        "strike_speed": speed,
        "strike_hold_s": STRIKE_HOLD_S,
        "directions": directions,
    }
    response = ArmResponse.from_dict(data)
    centre = tuple(ws.center)
    poke = rig.run(centre, (POKE_SPEED, 0.0), POKE_HOLD_S)
    data["poke"] = {
        "speed": POKE_SPEED,
        "hold_s": POKE_HOLD_S,
        "step_error": poke_step_error(poke, rig.command_dt, rig.time_step),
        "model_error": model_error(poke, response, centre, rig.command_dt, rig.time_step),
        **response_of(poke, (1.0, 0.0), centre, POKE_HOLD_S, ws),
    }
    p0 = (ws.x_min + 0.1, ws.center[1])
    edge = rig.run(p0, (speed, 0.0), 0.6)
    data["edge_strike"] = {"start": list(p0), "hold_s": 0.6, **response_of(edge, (1.0, 0.0), p0, 0.6, ws)}
    p0 = _start_for(ws, DIRECTIONS["+x"], centre[1])
    strike = rig.run(p0, (speed, 0.0), STRIKE_HOLD_S)
    data["strike_model_error"] = model_error(strike, response, p0, rig.command_dt, rig.time_step)
    runs = [r for rows in directions.values() for r in rows] + [data["poke"], data["edge_strike"]]
    data["worst"] = {
        key: max(r[key] for r in runs)
        for key in ("qdot_max_ratio", "effort_max_ratio", "q_max_ratio", "past_edge")
    }
    return data


def write_arm_response(data, path):
    """Writes calibrate_arm's dict as JSON (atomically) to `path`."""
    from drake_pns.io import write_json_atomic

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, data)
