"""The fast training scene: table, object, planar pusher, point contact, TAMSI.

Why this model (measured in docs/PHYSICS.md and by `pns check-physics`):

- One small plant per environment. Drake's SAP-based discrete solvers (lagged, similar, sap)
  cost ~180 us per step for this tiny scene in contact; TAMSI costs ~55 us. TAMSI is deprecated
  in Drake but present in the pinned drake==1.51.1.
- Time step 1/72 s (3 steps per 24 Hz control step; the held command never changes mid-step).
  Semi-implicit Euler shortens a slide by v h / 2, a relative error mu g h / v: 4.3 % for the
  hardest strike (mu = 0.3, v = 0.94 m/s) at 1/72 s, 6.5 % at 1/48 s (over the 5 % the
  physics checks allow). A strike's restitution depends on where in the step the impact falls,
  so only a small e is realised within 0.1 (docs/PHYSICS.md).
- The object cannot roll or pitch: a prismatic z joint then a planar (x, y, yaw) joint. At this
  time step a free puck struck at 1 m/s tips or flips (DRAKE_NOTES); with the joints the tilt is
  zero by construction, while gravity still loads the contacts with m g, so sliding friction is
  exactly mu_d m g. Cost: pressure under an offset CoM does not shift (the joints carry that
  moment), see docs/PHYSICS.md.
- Friction is distributed over the footprint by small contact spheres: a ring of RING_COUNT = 4
  at 2/3 of the puck radius (a uniformly loaded disc has friction torque (2/3) mu N R while
  spinning, so the ring spins down like a disc), and the four corners of the box.
- Option `object_joint="free"` (EnvConfig.object_joint): the object is a free 6-DoF body, so
  the table's contact loads follow its centre of mass and friction acts under it (an off-centre
  CoM turns a poked object as in the hydroelastic scene). It stands on a disc (puck) or grid
  (box) of contact spheres whose support polygon contains every sampled CoM (else it tips at
  rest): FREE_FOOT_RINGS / FREE_BOX_GRID. Measured in docs/PHYSICS.md.
- Option `object_feet="area"` (EnvConfig.object_feet, with the free object): the contact spheres
  spread evenly over the footprint (AREA_FEET under the puck on a sunflower spiral, an
  AREA_BOX_GRID^2 grid of cell centres under the box) instead of rings and edges, because a
  free object's table friction then acts about its CoM with the lever arm of the hydroelastic
  puck and of a rigid box on a uniform layer (`pns check-physics`'s com_friction_radius,
  analysis/hydro_friction_radius.py; rim-heavy feet put it up to 1.7 x / 1.5 x too far out);
  and the pusher touches only a PUSHER_BAND_HEIGHT band at the object's mid-height,
  where the hydroelastic contact's centroid lies (point contact between the pusher's and the
  puck's parallel cylinders otherwise lands on the puck's top edge and tilts it). Measured in
  docs/PHYSICS.md.
- The pusher is velocity-commanded through an explicit, nearly deadbeat velocity loop
  u = K (v_cmd - v) with K = 0.9 m / h (TAMSI has no implicit PD actuators).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    Box,
    CollisionFilterDeclaration,
    Cylinder,
    GeometrySet,
    ProximityProperties,
    RoleAssign,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import PlanarJoint, PrismaticJoint, SpatialInertia
from pydrake.systems.primitives import Adder, Gain, MatrixGain

from drake_pns.config import OBJECT_FEET, OBJECT_JOINTS
from drake_pns.scene import models
from drake_pns.tasks import get_task

TRAINING_TIME_STEP = 1.0 / 72.0  # [s]
RING_COUNT = 4  # contact spheres of the planar object's ring
# Free puck: (radius [m], count) per ring of contact spheres; the outer ring reaches the rim so
# that the support polygon contains every CoM the properties sample (up to 0.7 r = 28 mm).
FREE_FOOT_RINGS = ((0.0, 1), (0.018, 4), (0.037, 7))
# Free box: a grid of contact spheres, this many per side, spanning the bottom face.
FREE_BOX_GRID = 3
# object_feet "area": feet on a sunflower spiral under the puck (equal areas: radius
# r_max sqrt((i + 0.5) / n), the golden angle apart); 24 or more tip no puck at rest with the
# largest CoM offset (12-19 tip over); 36 give a friction radius about the CoM of 26.4 / 22.4 /
# 12.7 mm at CoM 0 / 14 / 28 mm against the hydroelastic puck's 26.5 / 21.0 / 11.6.
AREA_FEET = 36
# 6 x 6 under the box: 40.6 / 36.0 / 28.8 mm at CoM 0 / 17.5 / 35 mm, a rigid box on a uniform
# layer 38.3 / 34.2 / 27.8 (the shipped hydroelastic box 33.7 / 26.2 / 11.1, not converged).
AREA_BOX_GRID = 6  # feet per side under the box, at the centres of equal cells
PUSHER_BAND_HEIGHT = 0.004  # [m] the object's pusher-contact band at mid-height (object_feet "area")
GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))  # [rad]
CONTACT_SPHERE_RADIUS = 0.003  # [m]
FOOT_DROP = 0.001  # contact spheres reach this far below the object's collision shape [m]
FOOT_STIFFNESS = 1e5  # point-contact stiffness of the object-table contact [N/m]
FOOT_DISSIPATION = 50.0  # Hunt-Crossley dissipation of the object-table contact [s/m]
FOOT_FRICTION = 1.0  # fixed; the table's coefficient is set so the pair gives mu_d (apply.py)
VELOCITY_LOOP_FRACTION = 0.9  # fraction of the velocity error removed per time step


@dataclass
class ObjectHandles:
    """What property application and environments need to find in a plant."""

    model_instance: object
    body: object
    z_joint: object  # None for a free body
    planar_joint: object  # None for a free body
    contact_geometries: tuple  # geometries that touch the pusher (restitution lives here)
    support_geometries: tuple  # geometries that touch the table (friction lives here)
    table_geometries: tuple
    rest_height: float  # z of the body origin when resting on the table [m]
    foot_friction: float = None  # fixed friction of the contact spheres; None without spheres


@dataclass
class PusherHandles:
    model_instance: object
    x_joint: object
    y_joint: object
    body: object
    geometries: tuple


@dataclass
class TrainingScene:
    task: str
    plant: object
    scene_graph: object
    object: ObjectHandles
    pusher: PusherHandles
    time_step: float
    origin: tuple = (0.0, 0.0)  # world (x, y) of this copy's table centre [m]


def _foot_points(shape, free=False, layout="rings"):
    """Contact sphere centres in the object frame [m] (layout.ObjectShape `shape`). Planar
    object: a ring of RING_COUNT at 2/3 of a cylinder's radius, the corners of a box. Free
    object: the rings FREE_FOOT_RINGS under a cylinder, a FREE_BOX_GRID^2 grid under a box;
    with `layout` "area", AREA_FEET on a sunflower spiral to the rim less a sphere radius, or an
    AREA_BOX_GRID^2 grid of cell centres."""
    z = -0.5 * shape.height - FOOT_DROP + CONTACT_SPHERE_RADIUS
    if layout == "area":
        if shape.kind == "cylinder":
            r_max = shape.size[0] - CONTACT_SPHERE_RADIUS
            i = np.arange(AREA_FEET)
            r, a = r_max * np.sqrt((i + 0.5) / AREA_FEET), GOLDEN_ANGLE * i
            return [(float(x), float(y), z) for x, y in zip(r * np.cos(a), r * np.sin(a))]
        sx, sy, _ = shape.size
        cells = (np.arange(AREA_BOX_GRID) + 0.5) / AREA_BOX_GRID - 0.5
        return [(float(cx * sx), float(cy * sy), z) for cx in cells for cy in cells]
    if shape.kind == "cylinder":
        rings = FREE_FOOT_RINGS if free else ((2.0 * shape.size[0] / 3.0, RING_COUNT),)
        points = []
        for r, n in rings:
            angles = 2.0 * np.pi * np.arange(n) / n
            points += [(r * np.cos(a), r * np.sin(a), z) for a in angles]
        return points
    sx, sy, _ = shape.size
    inset = CONTACT_SPHERE_RADIUS
    steps = np.linspace(-1.0, 1.0, FREE_BOX_GRID) if free else (-1, 1)
    return [(cx * (0.5 * sx - inset), cy * (0.5 * sy - inset), z) for cx in steps for cy in steps]


def AddTable(plant, parser, origin=(0.0, 0.0)):
    table = models.AddModel(parser, models.TABLE)
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName("table_top", table),
        RigidTransform([origin[0], origin[1], 0.0]),
    )
    return table


def AddPlanarPusher(plant, parser):
    instance = models.AddModel(parser, models.PLANAR_PUSHER)
    body = plant.GetBodyByName("pusher", instance)
    return PusherHandles(
        model_instance=instance,
        x_joint=plant.GetJointByName("pusher_x", instance),
        y_joint=plant.GetJointByName("pusher_y", instance),
        body=body,
        geometries=(),
    )


def AddObject(plant, parser, task, *, planar, feet, layout="rings", scene_graph=None):
    """The task's object (the puck or the box); `planar` adds the no-roll/no-pitch joints,
    `feet` the contact spheres of the training scene (the planar pattern with the joints, the
    free one without; `layout` "area": evenly spread, and the pusher band, which copies the
    shape's proximity properties from `scene_graph`). `task`: a Task or its name."""
    shape = get_task(task).object
    instance = models.AddModel(parser, shape.model_file)
    body = plant.GetBodyByName(shape.body, instance)
    z_joint = planar_joint = None
    if planar:
        carrier = plant.AddRigidBody("object_z_carrier", instance, SpatialInertia.Zero())
        z_joint = plant.AddJoint(
            PrismaticJoint("object_z", plant.world_frame(), carrier.body_frame(), [0, 0, 1])
        )
        planar_joint = plant.AddJoint(
            PlanarJoint("object_planar", carrier.body_frame(), body.body_frame(), [0, 0, 0])
        )
    rest = 0.5 * shape.height
    if feet:
        props = ProximityProperties()
        AddContactMaterial(
            dissipation=FOOT_DISSIPATION,
            point_stiffness=FOOT_STIFFNESS,
            friction=CoulombFriction(FOOT_FRICTION, FOOT_FRICTION),
            properties=props,
        )
        for i, p in enumerate(_foot_points(shape, free=not planar, layout=layout)):
            plant.RegisterCollisionGeometry(
                body, RigidTransform(p), Sphere(CONTACT_SPHERE_RADIUS), f"foot_{i}", props
            )
        rest += FOOT_DROP
    if layout == "area":
        # a thin copy of the shape's side at mid-height, with the shape's proximity properties
        # (friction and dissipation are set per episode on the pusher-facing geometries)
        shape_geometry = plant.GetCollisionGeometriesForBody(body)[0]  # the model file's, parsed first
        band_props = ProximityProperties(scene_graph.model_inspector().GetProximityProperties(shape_geometry))
        band = (
            Cylinder(shape.size[0], PUSHER_BAND_HEIGHT)
            if shape.kind == "cylinder"
            else Box(shape.size[0], shape.size[1], PUSHER_BAND_HEIGHT)
        )
        plant.RegisterCollisionGeometry(body, RigidTransform(), band, "pusher_band", band_props)
    return ObjectHandles(
        instance, body, z_joint, planar_joint, (), (), (), rest, FOOT_FRICTION if feet else None
    )


def _finish_handles(plant, scene_graph, obj, pusher, *, point_contact=False, table_instance=None):
    """Fill in geometry ids (known only after Finalize) and filter pusher-table contact. For the
    point-contact scene, also drop the hydroelastic properties (unused there, and they make
    every per-episode property change re-mesh the geometry: ~0.8 ms each) and filter the
    object's shape against the table (only its contact spheres touch the table)."""
    inspector = scene_graph.model_inspector()
    obj_geoms = plant.GetCollisionGeometriesForBody(obj.body)
    feet = tuple(g for g in obj_geoms if inspector.GetName(g).split("::")[-1].startswith("foot_"))
    band = tuple(g for g in obj_geoms if inspector.GetName(g).split("::")[-1] == "pusher_band")
    shape = tuple(g for g in obj_geoms if g not in feet and g not in band)
    table_body = (
        plant.GetBodyByName("table_top")
        if table_instance is None
        else plant.GetBodyByName("table_top", table_instance)
    )
    table = tuple(plant.GetCollisionGeometriesForBody(table_body))
    pusher_geoms = tuple(plant.GetCollisionGeometriesForBody(pusher.body))
    obj.contact_geometries = band if band else shape
    obj.support_geometries = feet if feet else shape
    obj.table_geometries = table
    pusher.geometries = pusher_geoms
    filters = CollisionFilterDeclaration().ExcludeBetween(
        GeometrySet(list(pusher_geoms)), GeometrySet(list(table))
    )
    if band:  # the pusher touches the band only, the table the feet only
        filters.ExcludeBetween(GeometrySet(list(shape)), GeometrySet(list(pusher_geoms)))
        filters.ExcludeBetween(GeometrySet(list(band)), GeometrySet(list(table)))
    if point_contact:
        filters.ExcludeBetween(GeometrySet(list(shape)), GeometrySet(list(table)))
        if obj.planar_joint is None and feet:
            # The pusher's bottom (3 mm above the table) would catch a foot that reaches the
            # rim and press the free object into the table: only the object's shape touches it.
            filters.ExcludeBetween(GeometrySet(list(pusher_geoms)), GeometrySet(list(feet)))
        for g in shape + band + table + pusher_geoms:
            props = ProximityProperties(inspector.GetProximityProperties(g))
            if props.HasGroup("hydroelastic"):
                props.RemoveProperty("hydroelastic", "compliance_type")
                for name in list(props.GetPropertiesInGroup("hydroelastic")):
                    props.RemoveProperty("hydroelastic", name)
            scene_graph.AssignRole(plant.get_source_id(), g, props, RoleAssign.kReplace)
    scene_graph.collision_filter_manager().Apply(filters)


def AddPusherVelocityLoop(builder, plant, pusher, time_step, suffix=""):
    """Explicit velocity loop u = K (v_cmd - v), K = 0.9 m/h per axis; returns the input port
    that takes the commanded pusher velocity (vx, vy) [m/s]."""
    m_x = pusher.body.default_mass() + plant.GetBodyByName("carriage", pusher.model_instance).default_mass()
    m_y = pusher.body.default_mass()
    k = VELOCITY_LOOP_FRACTION / time_step * np.array([m_x, m_y])
    nq, nv = plant.num_positions(), plant.num_velocities()
    select = np.zeros((2, nq + nv))
    select[0, nq + pusher.x_joint.velocity_start()] = -k[0]
    select[1, nq + pusher.y_joint.velocity_start()] = -k[1]
    feedback = builder.AddNamedSystem("pusher_velocity_feedback" + suffix, MatrixGain(select))
    feedforward = builder.AddNamedSystem("pusher_velocity_gain" + suffix, Gain(k))
    total = builder.AddNamedSystem("pusher_velocity_loop" + suffix, Adder(2, 2))
    builder.Connect(plant.get_state_output_port(), feedback.get_input_port())
    builder.Connect(feedback.get_output_port(), total.get_input_port(0))
    builder.Connect(feedforward.get_output_port(), total.get_input_port(1))
    builder.Connect(total.get_output_port(), plant.get_actuation_input_port(pusher.model_instance))
    return feedforward.get_input_port()


COPY_SPACING = 3.0  # [m] between the tables of copies sharing one plant (they never touch)


def AddTrainingScene(
    builder, task, *, time_step=TRAINING_TIME_STEP, object_joint="planar", object_feet="rings"
):
    """Table + object + planar pusher with the fast contact model. Returns (scene, the
    pusher-velocity command input port)."""
    ((scene, command),) = AddTrainingScenes(
        builder, task, copies=1, time_step=time_step, object_joint=object_joint, object_feet=object_feet
    )
    return scene, command


def AddTrainingScenes(
    builder, task, *, copies, time_step=TRAINING_TIME_STEP, object_joint="planar", object_feet="rings"
):
    """`copies` independent training scenes in ONE plant, their tables COPY_SPACING apart
    along x. With TAMSI and point contact this is cheaper per environment than one plant each
    (measured: 4 copies cost ~30 % less per environment step than 1; docs/PHYSICS.md), unlike
    SAP/hydroelastic. `object_joint`: "planar" (no roll or pitch) or "free" (a 6-DoF body; see
    the module docstring); `object_feet`: "rings" or "area" (free only; the module docstring).
    Returns [(scene, command input port)] per copy."""
    task = get_task(task).name  # an unknown name fails here; the scenes keep the name
    if object_joint not in OBJECT_JOINTS:
        raise ValueError(f"unknown object_joint {object_joint!r}; known: {', '.join(OBJECT_JOINTS)}")
    if object_feet not in OBJECT_FEET or (object_feet != "rings" and object_joint != "free"):
        raise ValueError(
            f"object_feet {object_feet!r} with object_joint {object_joint!r}: 'area' needs 'free'"
        )
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=time_step,
            contact_model="point",
            discrete_contact_approximation="tamsi",
            use_sampled_output_ports=False,
        ),
        builder,
    )
    parser = models.MakeParser(plant)
    parser.SetAutoRenaming(True)
    parts = []
    for i in range(copies):
        origin = (COPY_SPACING * i, 0.0)
        table = AddTable(plant, parser, origin)
        parts.append(
            (
                origin,
                table,
                AddObject(
                    plant,
                    parser,
                    task,
                    planar=object_joint == "planar",
                    feet=True,
                    layout=object_feet,
                    scene_graph=scene_graph,
                ),
                AddPlanarPusher(plant, parser),
            )
        )
    plant.Finalize()
    out = []
    for i, (origin, table, obj, pusher) in enumerate(parts):
        _finish_handles(plant, scene_graph, obj, pusher, point_contact=True, table_instance=table)
        command = AddPusherVelocityLoop(builder, plant, pusher, time_step, suffix="" if i == 0 else f"_{i}")
        out.append((TrainingScene(task, plant, scene_graph, obj, pusher, time_step, origin), command))
    return out
