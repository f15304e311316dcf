"""The deployed arm's tip response as a plain-numpy model, built from arm_response.json.

``pns calibrate arm`` (drake_pns.scene.arm_calibration) measures how the deployed iiwa's tip
answers a step in the planar velocity command and writes models/calibration/arm_response.json:
per command direction ("+x", "-x", "+y", "-y") and lane (the cross coordinate [m]) a delay [s],
a speed ceiling [m/s] (and its profile along the lane) and an acceleration [m/s^2], with the arm, mount, model-file hash, time
steps and gains it was measured on (``measured_on``).

:class:`ArmResponse` holds those tables; :class:`ArmResponseFilter` applies them to a stream of
commands (N environments at once): the command is delayed, its speed capped at the ceiling of
the lane and direction the tip is on, and the tip velocity moves towards it at most at the
measured acceleration. ``step`` returns the tip's mean velocity over the next control period,
which is what a training pusher that holds one velocity per control step should be given.

No pydrake, no torch: the training environment can import it.
"""

import json
import math
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_pns.tasks import get_task

ARM_RESPONSE_FORMAT = "drake_pns.arm_response/1"
DIRECTIONS = ("+x", "-x", "+y", "-y")
CALIBRATION_DIR = Path(__file__).resolve().parents[2] / "models" / "calibration"
DEFAULT_PATH = CALIBRATION_DIR / "arm_response.json"
"""Striking's file (the first one measured, and the default); other tasks: `path_for(task)`."""


def path_for(task):
    """The arm-response file of a task's arm setup (its mount and workspace differ; the Task's
    arm_response_file): models/calibration/arm_response.json for Striking,
    arm_response_edge_pushing.json for Edge Pushing."""
    return CALIBRATION_DIR / get_task(task).arm_response_file


class ArmResponseMismatch(ValueError):
    """An arm_response.json measured on another arm, mount, model file or time step."""


class ArmResponseMissing(FileNotFoundError):
    """No arm-response file for the task's arm setup (`pns calibrate arm --task T` writes it)."""


def _differences(expected, found, prefix=""):
    """Keys whose values differ between two `measured_on` dicts (floats to 1e-9 relative)."""
    out = []
    for key, want in expected.items():
        have = found.get(key, "<missing>")
        if isinstance(want, dict) and isinstance(have, dict):
            out += _differences(want, have, f"{prefix}{key}.")
        elif not _same(want, have):
            out.append(f"{prefix}{key}: file has {have!r}, this arm has {want!r}")
    return out


def _same(a, b):
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


@dataclass(frozen=True)
class ArmResponse:
    """Per-direction tables (lane [m] -> delay [s], speed ceiling [m/s], acceleration [m/s^2])."""

    lanes: dict  # direction -> (L,) cross coordinate [m], increasing
    delay: dict  # direction -> (L,) [s]
    speed_ceiling: dict  # direction -> (L,) [m/s]
    acceleration: dict  # direction -> (L,) [m/s^2]
    measured_on: dict  # what it was measured on (arm_calibration.arm_fingerprint)
    profiles: dict = None  # direction -> per lane (along (K,) [m], speed (K,) [m/s]) or None

    @classmethod
    def from_dict(cls, data, source="<dict>"):
        if data.get("format") != ARM_RESPONSE_FORMAT:
            raise ValueError(f"{source}: not an arm response file (format {data.get('format')!r})")
        tables = {k: {} for k in ("lanes", "delay", "speed_ceiling", "acceleration", "profiles")}
        for d in DIRECTIONS:
            rows = sorted(data["directions"][d], key=lambda r: r["lane"])
            tables["lanes"][d] = np.array([r["lane"] for r in rows], dtype=float)
            for key in ("delay", "speed_ceiling", "acceleration"):
                tables[key][d] = np.array([r[key] for r in rows], dtype=float)
            tables["profiles"][d] = [_profile(r) for r in rows]
        return cls(measured_on=dict(data["measured_on"]), **tables)

    @classmethod
    def load(cls, path=DEFAULT_PATH, expected=None, task=None):
        """Reads `path`; with `expected` (a measured_on dict, e.g. arm_fingerprint() of the arm
        in use) a file measured on anything else is an ArmResponseMismatch naming the file and
        every key that differs; with `task`, a file measured for another task's arm setup is one
        too. A missing file is an ArmResponseMissing naming `pns calibrate arm`."""
        path = Path(path)
        if not path.is_file():
            hint = "" if task is None else f" --task {task}"
            raise ArmResponseMissing(f"arm response {path} is missing; run `pns calibrate arm{hint}`")
        data = json.loads(path.read_text())
        response = cls.from_dict(data, str(path))
        if task is not None and response.measured_on.get("task") != task:
            raise ArmResponseMismatch(
                f"{path} was measured for task {response.measured_on.get('task')!r}'s arm setup, not {task!r}"
                f" (run `pns calibrate arm --task {task}`)"
            )
        if expected is not None:
            diff = _differences(expected, response.measured_on)
            if diff:
                raise ArmResponseMismatch(
                    f"{path} was measured on another arm setup: "
                    + "; ".join(diff)
                    + " (run `pns calibrate arm`)"
                )
        return response

    def _table(self, key, direction, lane):
        return np.interp(lane, self.lanes[direction], getattr(self, key)[direction])

    def _ceiling(self, direction, p_xy):
        """Speed ceiling [m/s] along `direction` at tip positions p_xy (N, 2): each lane's
        profile along the direction (its lane ceiling where it has none), interpolated across
        lanes."""
        axis = 0 if direction[1] == "x" else 1
        sign = 1.0 if direction[0] == "+" else -1.0
        lanes, along = self.lanes[direction], sign * p_xy[:, axis]
        per_lane = np.array(
            [
                np.full_like(along, c) if prof is None else np.interp(along, *prof)
                for c, prof in zip(self.speed_ceiling[direction], self.profiles[direction])
            ]
        )  # (L, N)
        cross = p_xy[:, 1 - axis]
        return np.array([np.interp(cross[i], lanes, per_lane[:, i]) for i in range(len(cross))])

    def limits(self, p_xy, v_cmd):
        """(delay [s], speed ceiling [m/s], acceleration [m/s^2]) for commands v_cmd (N, 2) with
        the tip at p_xy (N, 2): the +-x and +-y tables at the tip's lane, weighted by |cos| and
        |sin| of the command's direction (a zero command takes the +x values)."""
        p_xy, v_cmd = np.atleast_2d(p_xy), np.atleast_2d(v_cmd)
        w = np.abs(v_cmd) / np.maximum(np.abs(v_cmd).sum(axis=1, keepdims=True), 1e-12)
        w[np.abs(v_cmd).sum(axis=1) == 0.0] = (1.0, 0.0)
        # only the directions some command points along (all four for a mixed batch)
        needed = {"+x" if x >= 0.0 else "-x" for x in v_cmd[:, 0]} | {
            "+y" if y >= 0.0 else "-y" for y in v_cmd[:, 1]
        }
        zeros = np.zeros(len(p_xy))
        out = []
        for key in ("delay", "speed_ceiling", "acceleration"):
            look = self._ceiling if key == "speed_ceiling" else None
            vals = {}
            for d in DIRECTIONS:
                lane = p_xy[:, 1] if d[1] == "x" else p_xy[:, 0]
                vals[d] = (look(d, p_xy) if look else self._table(key, d, lane)) if d in needed else zeros
            x_val = np.where(v_cmd[:, 0] >= 0.0, vals["+x"], vals["-x"])
            y_val = np.where(v_cmd[:, 1] >= 0.0, vals["+y"], vals["-y"])
            out.append(w[:, 0] * x_val + w[:, 1] * y_val)
        return tuple(out)

    def limits_one(self, p_xy, v_cmd):
        """`limits` for one environment, in plain floats: (delay [s], speed ceiling [m/s],
        acceleration [m/s^2]) for the command v_cmd (2,) with the tip at p_xy (2,). The same
        arithmetic as `limits` (tests/test_arm_response.py holds them equal) at a tenth of its
        cost: numpy's per-call overhead on length-1 arrays was most of a training step's Python
        (docs/EXPERIMENTS.md, session 9)."""
        tables = self.__dict__.get("_scalar_tables")
        if tables is None:
            tables = _ScalarTables(self)
            object.__setattr__(self, "_scalar_tables", tables)  # a cache of the frozen tables
        return tables.limits(float(p_xy[0]), float(p_xy[1]), float(v_cmd[0]), float(v_cmd[1]))

    def filter(self, num_envs=1, control_dt=1.0 / 24.0, substeps=16):
        return ArmResponseFilter(self, num_envs=num_envs, control_dt=control_dt, substeps=substeps)


def _interp(x, xp, fp):
    """np.interp(x, xp, fp) for one float x and lists xp (increasing), fp: the ends held."""
    if x <= xp[0]:
        return fp[0]
    if x >= xp[-1]:
        return fp[-1]
    i = bisect_right(xp, x) - 1
    slope = (fp[i + 1] - fp[i]) / (xp[i + 1] - xp[i])
    return slope * (x - xp[i]) + fp[i]


class _ScalarTables:
    """An ArmResponse's tables as Python lists, for ArmResponse.limits_one."""

    def __init__(self, response):
        self.lanes = {d: response.lanes[d].tolist() for d in DIRECTIONS}
        self.delay = {d: response.delay[d].tolist() for d in DIRECTIONS}
        self.acceleration = {d: response.acceleration[d].tolist() for d in DIRECTIONS}
        self.ceiling = {d: response.speed_ceiling[d].tolist() for d in DIRECTIONS}
        self.profiles = {
            d: [None if p is None else (p[0].tolist(), p[1].tolist()) for p in response.profiles[d]]
            for d in DIRECTIONS
        }

    def _ceiling(self, d, px, py):
        along, cross = (px, py) if d[1] == "x" else (py, px)
        if d[0] == "-":
            along = -along
        per_lane = [
            c if prof is None else _interp(along, *prof) for c, prof in zip(self.ceiling[d], self.profiles[d])
        ]
        return _interp(cross, self.lanes[d], per_lane)

    def limits(self, px, py, vx, vy):
        ax, ay = abs(vx), abs(vy)
        total = ax + ay
        if total == 0.0:
            wx, wy = 1.0, 0.0
        else:
            wx, wy = ax / max(total, 1e-12), ay / max(total, 1e-12)
        dx, dy = ("+x" if vx >= 0.0 else "-x"), ("+y" if vy >= 0.0 else "-y")
        delay = wx * _interp(py, self.lanes[dx], self.delay[dx]) + wy * _interp(
            px, self.lanes[dy], self.delay[dy]
        )
        ceiling = wx * self._ceiling(dx, px, py) + wy * self._ceiling(dy, px, py)
        accel = wx * _interp(py, self.lanes[dx], self.acceleration[dx]) + wy * _interp(
            px, self.lanes[dy], self.acceleration[dy]
        )
        return delay, ceiling, accel


def _profile(row):
    """(along (K,) [m], speed (K,) [m/s]) of a row's ceiling_profile, None if it has none."""
    prof = row.get("ceiling_profile")
    if not prof or not prof["along"]:
        return None
    return np.array(prof["along"], dtype=float), np.array(prof["speed"], dtype=float)


class ArmResponseFilter:
    """The tip velocity the arm would give to held commands, for `num_envs` environments.

    State per environment: the previous command (N, 2) [m/s] (the one the delay still plays) and
    the tip velocity (N, 2) [m/s]. ``step(v_cmd, p_xy)`` integrates `substeps` sub-steps of the
    control period `control_dt` [s]: the target is the previous command for the first `delay`
    seconds and the new one after it, its speed capped at the ceiling, and the tip velocity moves
    towards it by at most acceleration x sub-step; returns the mean tip velocity over the period
    (N, 2) [m/s]. ``reset(mask)`` puts those environments at rest.
    """

    def __init__(self, response, *, num_envs=1, control_dt=1.0 / 24.0, substeps=16):
        self.response, self.dt, self.substeps = response, float(control_dt), int(substeps)
        self.previous = np.zeros((num_envs, 2))
        self.velocity = np.zeros((num_envs, 2))

    def reset(self, mask=None):
        mask = slice(None) if mask is None else mask
        self.previous[mask] = 0.0
        self.velocity[mask] = 0.0

    def step(self, v_cmd, p_xy):
        v_cmd = np.atleast_2d(np.asarray(v_cmd, dtype=float))
        if v_cmd.shape[0] == 1 and self.velocity.shape[0] == 1:
            return self._step_one(v_cmd[0], np.atleast_2d(p_xy)[0])
        delay, ceiling, accel = self.response.limits(p_xy, v_cmd)
        h = self.dt / self.substeps
        mean = np.zeros_like(self.velocity)
        for i in range(self.substeps):
            t = (i + 0.5) * h
            target = np.where((t < delay)[:, None], self.previous, v_cmd)
            speed = np.linalg.norm(target, axis=1, keepdims=True)
            target = target * np.minimum(1.0, ceiling[:, None] / np.maximum(speed, 1e-12))
            dv = target - self.velocity
            n = np.linalg.norm(dv, axis=1, keepdims=True)
            self.velocity = self.velocity + dv * np.minimum(1.0, (accel[:, None] * h) / np.maximum(n, 1e-12))
            mean += self.velocity / self.substeps
        self.previous = v_cmd.copy()
        return mean

    def _step_one(self, v_cmd, p_xy):
        """`step` for one environment in plain floats: the same arithmetic without numpy's
        per-call overhead (the vectorised loop on (1, 2) arrays cost as much as the Drake step of
        a free puck at 1/168 s; measured in docs/PHYSICS.md)."""
        delay, ceiling, accel = self.response.limits_one(p_xy, v_cmd)
        cx, cy = float(v_cmd[0]), float(v_cmd[1])
        px, py = float(self.previous[0, 0]), float(self.previous[0, 1])
        vx, vy = float(self.velocity[0, 0]), float(self.velocity[0, 1])
        h = self.dt / self.substeps
        step_max = accel * h
        mx = my = 0.0
        for i in range(self.substeps):
            tx, ty = (px, py) if (i + 0.5) * h < delay else (cx, cy)
            scale = min(1.0, ceiling / max(math.hypot(tx, ty), 1e-12))
            dx, dy = tx * scale - vx, ty * scale - vy
            k = min(1.0, step_max / max(math.hypot(dx, dy), 1e-12))
            vx, vy = vx + dx * k, vy + dy * k
            mx += vx / self.substeps
            my += vy / self.substeps
        self.velocity[0] = (vx, vy)
        self.previous[0] = (cx, cy)
        return np.array([[mx, my]])
