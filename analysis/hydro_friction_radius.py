"""How far from the CoM the table's friction acts, in the hydroelastic reference scene and in
refinements of it, against a rigid body on a uniform contact layer.

`pns check-physics` compares the training scene with the hydroelastic ("hifi") scene. This
script asks whether that reference is itself converged. It measures the friction lever arm
about the CoM (`drake_pns.scene.checks.friction_radius_about_com`: the resting object spun at
20 rad/s about its CoM, the torque from its spin-down over mu_d m g) at CoM offsets of 0, half
and the full com_y range, in these variants of the hifi scene (at 0.5 ms: the radius moves by
1 % from there to 1/16000 s; the scene's own 2 ms adds about 3 %):

- `shipped`: the model file's compliant primitive (Drake's medial-axis mesh), each contact
  polygon one quadrature point (Drake's default, "polygon");
- `triangles`: the same with `contact_surface_representation="triangle"` (each polygon split
  into triangles about its centroid: a finer quadrature of the same pressure field);
- `vtk:H`: the object's collision shape replaced by a layered tetrahedral mesh of cell size
  H [m] written here (Drake then builds the pressure field from each vertex's distance to the
  surface), so the contact surface has many small faces;
- `training`: the training scene of the task's preset (area feet), for comparison;

and the rigid-body value it should converge to: the object on a uniform elastic layer
(Winkler foundation: the pressure linear in position, clipped at zero where the object lifts
off, its centroid under the CoM), integrated here on a fine grid. Nothing in the repository is
changed; the meshes live in a temporary folder.

    python analysis/hydro_friction_radius.py --task edge_pushing --variants shipped,triangles,vtk:0.005 --json
"""

import argparse
import json
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from unittest import mock

import numpy as np

VARIANTS = ("shipped", "triangles", "vtk:0.01", "training")


def winkler_radius(shape, com, n=801):
    """The friction lever arm about the CoM [m] of a rigid object of `shape` (a tasks object
    shape: cylinder or box) on a uniform elastic layer, its CoM `com` [m] off centre along y:
    pressure p = max(0, a + b y) over the footprint with its centroid at `com`, and the
    pressure-weighted mean distance from the CoM."""
    if shape.kind == "cylinder":
        r = shape.half_extent
        g = np.linspace(-r, r, n)
        X, Y = np.meshgrid(g, g)
        inside = np.hypot(X, Y) <= r
    else:
        hx, hy = shape.size[0] / 2, shape.size[1] / 2
        X, Y = np.meshgrid(np.linspace(-hx, hx, n), np.linspace(-hy, hy, n))
        inside = np.ones_like(X, dtype=bool)

    def solve(pressure, lo, hi):
        """The member of the family pressure(s) whose centroid is the CoM (the centroid grows
        monotonically with s on [lo, hi]), by bisection."""
        for _ in range(60):
            s = 0.5 * (lo + hi)
            p = inside * pressure(s)
            lo, hi = (s, hi) if (p * Y).sum() / p.sum() < com else (lo, s)
        return p

    if com == 0.0:
        p = inside * 1.0
    else:
        k_hi = 1.0 / np.abs(Y[inside]).max()  # 1 + k y stays >= 0 up to this slope
        edge = inside * (1.0 + k_hi * Y)
        if (edge * Y).sum() / edge.sum() >= com:  # no lift-off: 1 + k y
            p = solve(lambda k: 1.0 + k * Y, 0.0, k_hi)
        else:  # lift-off: max(0, y - y0)
            p = solve(lambda y0: np.maximum(0.0, Y - y0), Y[inside].min(), Y[inside].max())
    return float((p * np.hypot(X, Y - com)).sum() / p.sum())


def rigid_radii(task):
    """winkler_radius at checks.friction_radii's offsets, keyed as it keys them."""
    from drake_pns.properties import property_set
    from drake_pns.scene import checks
    from drake_pns.tasks import get_task

    pset = property_set(task)
    com_max = pset.high[pset.index("com_y")]
    shape = get_task(task).object
    return {
        f"{1000 * f * com_max:.0f}mm": winkler_radius(shape, f * com_max)
        for f in (0.0, *checks.COM_FRACTIONS)
    }


def layered_mesh(shape, h):
    """A tetrahedral mesh (points (V, 3), tets (T, 4)) of `shape` with cells of about h [m]: a
    2-D triangulation of the footprint (Delaunay of rings for a disc, a split grid for a box) extruded in
    layers of h, each prism split into three tetrahedra by the lower-index rule (conforming)."""
    from scipy.spatial import Delaunay

    if shape.kind == "cylinder":
        r = shape.half_extent
        pts2 = [(0.0, 0.0)]
        rings = max(1, int(round(r / h)))
        for i in range(1, rings + 1):
            ri = r * i / rings
            m = max(6, int(round(2 * np.pi * ri / h)))
            phase = (i % 2) * np.pi / m
            pts2 += [
                (ri * np.cos(phase + 2 * np.pi * k / m), ri * np.sin(phase + 2 * np.pi * k / m))
                for k in range(m)
            ]
        pts2 = np.array(pts2)
        tri = Delaunay(pts2).simplices
    else:
        hx, hy = shape.size[0] / 2, shape.size[1] / 2
        gx = np.linspace(-hx, hx, max(2, int(round(2 * hx / h)) + 1))
        gy = np.linspace(-hy, hy, max(2, int(round(2 * hy / h)) + 1))
        pts2 = np.array([(x, y) for y in gy for x in gx])
        n = len(gx)
        tri = [
            t
            for j in range(len(gy) - 1)
            for i in range(n - 1)
            for t in (
                (j * n + i, j * n + i + 1, (j + 1) * n + i + 1),
                (j * n + i, (j + 1) * n + i + 1, (j + 1) * n + i),
            )
        ]
    height = shape.height
    zs = np.linspace(-height / 2, height / 2, max(2, int(round(height / h))) + 1)
    m = len(pts2)
    pts = np.array([(x, y, z) for z in zs for x, y in pts2])
    tets = []
    for k in range(len(zs) - 1):
        for t in tri:
            a, b, c = (int(v) + k * m for v in sorted(t))
            for tet in ((a, b, c, c + m), (a, b, b + m, c + m), (a, a + m, b + m, c + m)):
                p = pts[list(tet)]
                if np.dot(np.cross(p[1] - p[0], p[2] - p[0]), p[3] - p[0]) < 0:
                    tet = (tet[0], tet[2], tet[1], tet[3])
                tets.append(tet)
    return pts, np.array(tets)


def write_vtk(path, pts, tets):
    """A legacy-VTK unstructured grid of tetrahedra (what Drake reads for a compliant Mesh)."""
    with open(path, "w") as f:
        f.write("# vtk DataFile Version 3.0\nobject\nASCII\nDATASET UNSTRUCTURED_GRID\n")
        f.write(f"POINTS {len(pts)} double\n" + "".join(f"{x:.7f} {y:.7f} {z:.7f}\n" for x, y, z in pts))
        f.write(f"CELLS {len(tets)} {5 * len(tets)}\n" + "".join("4 %d %d %d %d\n" % tuple(t) for t in tets))
        f.write(f"CELL_TYPES {len(tets)}\n" + "10\n" * len(tets))


@contextmanager
def variant_scene(task, variant, folder):
    """Patches the hifi scene's construction for `variant` while the block runs."""
    from drake_pns.scene import hifi, models
    from drake_pns.tasks import get_task

    shape = get_task(task).object
    if variant in ("shipped", "training"):
        yield
    elif variant == "triangles":
        real = hifi.MultibodyPlantConfig
        with mock.patch.object(
            hifi, "MultibodyPlantConfig", lambda **kw: real(contact_surface_representation="triangle", **kw)
        ):
            yield
    elif variant.startswith("vtk:"):
        h = float(variant.split(":", 1)[1])
        pts, tets = layered_mesh(shape, h)
        vtk = Path(folder) / f"object_{h:g}.vtk"
        write_vtk(vtk, pts, tets)
        text = models.model_path(shape.model_file).read_text()
        start = text.index("<collision")
        g0 = text.index("<geometry>", start)
        g1 = text.index("</geometry>", g0) + len("</geometry>")
        sdf = Path(folder) / f"object_{h:g}.sdf"
        sdf.write_text(text[:g0] + f"<geometry><mesh><uri>{vtk.name}</uri></mesh></geometry>" + text[g1:])
        real = models.model_path
        with mock.patch.object(
            models, "model_path", lambda name: sdf if name == shape.model_file else real(name)
        ):
            yield
    else:
        raise ValueError(f"unknown variant {variant!r} (shipped, triangles, vtk:H, training)")


def radii(task, variant, time_step=0.0005):
    """{"<offset mm>": lever arm [m]} of one variant (checks.friction_radii's offsets)."""
    from drake_pns.scene import checks
    from drake_pns.scene.sim import SceneSim
    from drake_pns.training.pipeline import PipelineConfig

    with tempfile.TemporaryDirectory() as folder, variant_scene(task, variant, folder):
        if variant == "training":
            physics = PipelineConfig.for_task(task).physics
            sim = SceneSim(
                task,
                "training",
                object_joint=physics.object_joint,
                object_feet=physics.object_feet,
                time_step=physics.time_step or None,  # 0: the scene's default, as check-physics
            )
        else:
            sim = SceneSim(task, "hifi", time_step=time_step)
        return checks.friction_radii(sim)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="edge_pushing", choices=("striking", "edge_pushing"))
    ap.add_argument(
        "--variants", default=",".join(VARIANTS), help="comma-separated: shipped, triangles, vtk:H, training"
    )
    ap.add_argument(
        "--time-step", type=float, default=0.0005, help="the hydroelastic variants' plant step [s]"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        out = {"task": args.task, "time_step_s": args.time_step, "radius_m": {}}
        for v in args.variants.split(","):
            out["radius_m"][v] = radii(args.task, v, args.time_step)
            print(v, {k: round(1000 * r, 1) for k, r in out["radius_m"][v].items()}, "mm", flush=True)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out["radius_m"]["rigid_uniform_layer"] = rigid_radii(args.task)
    print(
        "rigid body on a uniform layer",
        {k: round(1000 * r, 1) for k, r in out["radius_m"]["rigid_uniform_layer"].items()},
        "mm",
    )
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
