"""Tutorial 1: build a Striking scene, look at it in meshcat, strike the puck.

Run:  python tutorials/01_build_and_view_scene.py          (opens a meshcat server; URL printed)
      python tutorials/01_build_and_view_scene.py --quick  (no server, a short run; used by tests)
"""

import argparse

import numpy as np

from drake_pns import layout
from drake_pns.properties import STRIKING
from drake_pns.scene.sim import SceneSim


def main(quick=False):
    meshcat = None
    if not quick:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()  # the caller (this script) owns the server, never the library
        print("open", meshcat.web_url())
    # The high-fidelity scene: hydroelastic contact, free puck, planar pusher, 2 ms steps.
    sim = SceneSim("striking", "hifi", meshcat=meshcat)
    # A property vector in the order of STRIKING.names; nominal() is the middle of each range.
    props = STRIKING.nominal()
    props[STRIKING.index("dynamic_friction")] = 0.1
    sim.reset(props, object_xy_yaw=(0.0, 0.0, 0.0), pusher_xy=layout.STRIKING.pusher_start)
    # Strike along +x at 0.8 m/s for 0.15 s, then stop the pusher and let the puck slide.
    sim.command((0.8, 0.0))
    sim.advance(0.15)
    sim.command((0.0, 0.0))
    sim.advance(0.3 if quick else 2.0)
    x, y, yaw = sim.object_pose()
    print(f"puck at x = {x:.3f} m, y = {y:.3f} m, yaw = {np.degrees(yaw):.1f} deg")
    if not quick:
        input("press Enter to exit ")
    return x


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    main(parser.parse_args().quick)
