"""The restitution calibration map: for one scene, the monotone map between the coefficient of
restitution e and the Hunt-Crossley dissipation d [s/m] that realises it.

Drake's point and hydroelastic contact have no restitution coefficient, only d; the map,
measured by drake_pns.scene.restitution_calibration (`pns calibrate`) and stored in
models/calibration/restitution.json, turns the property e into d. The realisable range of e is
what the map covers; a request outside it is a CalibrationError.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drake_pns.io import write_json_atomic
from drake_pns.scene.models import MODELS_DIR
from drake_pns.scene.training import TRAINING_TIME_STEP

CALIBRATION_FILE = MODELS_DIR / "calibration" / "restitution.json"

E_TOLERANCE = 0.01
MAX_ABS_ERROR = 0.1
"""A dissipation whose worst measured e (over speeds, masses, impact phases) is further than
this from the map's value is not part of the map: the map's range is what the scene realises
within it (the same tolerance `pns check-physics` applies to restitution)."""


class CalibrationError(RuntimeError):
    """A restitution outside the calibrated range, or a missing or incomplete calibration file."""


@dataclass
class RestitutionMap:
    """Monotone map between restitution e and dissipation d for one scene."""

    dissipations: list  # increasing [s/m]
    restitutions: list  # mid-spread measured e at each d (made non-increasing)
    meta: dict = field(default_factory=dict)

    @property
    def e_range(self):
        return (min(self.restitutions), max(self.restitutions))

    def dissipation(self, e):
        lo, hi = self.e_range
        # A request within E_TOLERANCE of the realised range is served by its end (an error far
        # below the 0.1 the physics checks allow). A legacy scene whose map says so
        # (meta "above_range": "clamp") serves a request above its range by its largest e: the
        # planar 1/72 s Striking scene, kept for speed in tests, realises e only to 0.126 while
        # Striking samples [0, 0.16] for its free-puck scene; `pns check-physics` measures the
        # error this leaves (docs/PHYSICS.md).
        if e > hi + E_TOLERANCE and self.meta.get("above_range") == "clamp":
            return float(self.dissipations[int(np.argmax(self.restitutions))])
        if not (lo - E_TOLERANCE <= e <= hi + E_TOLERANCE):
            raise CalibrationError(
                f"restitution {e:g} is outside the range [{lo:.3f}, {hi:.3f}] this scene realises"
            )
        # np.interp needs increasing x: e decreases with d.
        return float(np.interp(min(max(e, lo), hi), self.restitutions[::-1], self.dissipations[::-1]))

    def restitution(self, d):
        return float(np.interp(d, self.dissipations, self.restitutions))


def save_restitution_maps(maps, path=CALIBRATION_FILE):
    data = {
        key: {"dissipations": m.dissipations, "restitutions": m.restitutions, "meta": m.meta}
        for key, m in maps.items()
    }
    write_json_atomic(path, data)


def scene_key(task, fidelity, object_joint="planar", time_step=None, object_feet="rings"):
    """The calibration's key of one scene. The restitution a dissipation produces depends on
    the time step, the object's joints and its pusher contact, so every training variant has
    its own entry: the planar 1/72 s scene keeps the plain `<task>/training`, others are
    `<task>/training/<joint>@<1/h>Hz` (e.g. `striking/training/free@168Hz`), with `+area` after
    the joint for object_feet "area" (`striking/training/free+area@168Hz`). The hifi scene has
    one key per task."""
    if fidelity != "training":
        return f"{task}/{fidelity}"
    h = TRAINING_TIME_STEP if not time_step else float(time_step)
    if object_joint == "planar" and abs(h - TRAINING_TIME_STEP) < 1e-12:
        return f"{task}/training"
    feet = "" if object_feet == "rings" else f"+{object_feet}"
    return f"{task}/training/{object_joint}{feet}@{1.0 / h:.0f}Hz"


def load_restitution_map(
    task, fidelity, path=CALIBRATION_FILE, *, object_joint="planar", time_step=None, object_feet="rings"
):
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"restitution calibration {path} is missing; run `pns calibrate`")
    data = json.loads(path.read_text())
    key = scene_key(task, fidelity, object_joint, time_step, object_feet)
    if key not in data:
        flags = (
            ""
            if key.count("/") < 2
            else f" --object-joint {object_joint} --time-step 1/{1.0 / time_step:.0f}"
            + ("" if object_feet == "rings" else f" --object-feet {object_feet}")
        )
        raise CalibrationError(f"{path} has no calibration for {key}; run `pns calibrate restitution{flags}`")
    entry = data[key]
    return RestitutionMap(entry["dissipations"], entry["restitutions"], entry.get("meta", {}))
