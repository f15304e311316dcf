"""Does a push along the line through the box's centre of mass keep an off-centre box straight?

`drake_pns.envs.expert.EdgePushExpert` lines the pusher up on the line through the box's CoM
(the line-up of the Edge strike expert, EdgeStrikeExpert, the task policy's warm start) because
a push at the box's centre turns an off-centre box 86-120 deg over 30 cm where a push through
its CoM turns it under 6 deg, in the training and the hydroelastic scene alike
(docs/EXPERIMENTS.md, session 16).

    python analysis/edge_push_expert.py --line-probe

Until 2026-12-22 the Edge Pushing workspace reached past the target and EdgePushExpert carried
the box to rest on it: this script's `run()` measured that task (0.997 of 300 boxes, 0.973 told
no property; docs/EXPERIMENTS.md session 16, the script as of commit f34fd73). The box is now
released short of the target (layout.EDGE_PUSHING), and that measurement is
analysis/edge_slide_feasibility.py's.
"""

import argparse
import json
import sys


def line_probe(com_ys=(0.0, 0.02, 0.035), speed=0.3, duration=1.0, fidelities=("training", "hifi")):
    """A 30 cm push along +x at `speed` [m/s] for `duration` [s] with the pusher at the box's
    centre line and on the line through its CoM, in the training scene (the preset's physics)
    and the hydroelastic one (`drake_pns.scene.checks.push_to_rest`, mass 0.3 kg, mu 0.2, the
    pusher 1 cm behind): {"<scene>/<com_y mm>/<centre|com>": (yaw turned [deg], x travelled
    [m], y [m])}; `fidelities`: which of the two scenes."""
    from drake_pns.scene.checks import COM_START, push_to_rest
    from drake_pns.scene.sim import SceneSim
    from drake_pns.training.pipeline import PipelineConfig

    physics = PipelineConfig.for_task("edge_pushing").physics
    scenes = {
        "training": dict(
            object_joint=physics.object_joint, object_feet=physics.object_feet, time_step=physics.time_step
        ),
        "hifi": {},
    }
    out = {}
    for fidelity in fidelities:
        sim = SceneSim("edge_pushing", fidelity, **scenes[fidelity])
        for com_y in com_ys:
            for where, pusher_y in (("centre", 0.0), ("com", com_y)):
                yaw, (x, y), _ = push_to_rest(
                    sim, com_y, speed, duration, duration + 1.0, pusher_y=pusher_y, mass=0.3, gap=0.01
                )
                out[f"{fidelity}/{1000 * com_y:.0f}mm/{where}"] = (
                    round(yaw, 1),
                    round(float(x - COM_START[0]), 3),
                    round(float(y), 4),
                )
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--line-probe", action="store_true", help="the centre vs CoM-line push comparison")
    ap.parse_args(argv)
    print(json.dumps(line_probe()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
