"""The peg-insertion scene, built with `mujoco.MjSpec` from primitive geoms.

A floating two-finger gripper (x, y, z slides under position servos) squeezes a free peg between
two tactile pads with a constant force, so the peg is held by friction alone. All pegs and all
(peg, holder style) holders live in one model; a reset parks the unused ones (hidden, collision
off, gravity compensated) and moves the chosen holder to the episode's hole offset. One model
means one renderer context and no recompilation per episode.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from m3l_eval.envs.camera import OrbitPose
from m3l_eval.envs.gripper_parts import (  # noqa: F401  (re-exported: the hand's sizes and colours)
    GRIP_FORCE, GRIPPER_RGBA, PAD_HALF, PAD_RGBA, PAD_THICKNESS, SKIN, TAXEL_RESOLUTION,
    add_finger_actuators, add_hand, add_position_servo, add_taxel_plate, euler_quat,
)
from m3l_eval.envs.pegs import HOLDER_STYLES, PEG_LENGTH, PEG_SHAPES, hole_walls
from m3l_eval.envs.rendering import configure_fast_visuals

CAMERA = "scene_cam"
DEFAULT_CAMERA = OrbitPose(azimuth=60.0, elevation=-45.0, distance=0.5, lookat=(0.02, 0.02, 0.05))
PEG_RGBA = (0.85, 0.45, 0.12, 1.0)
TABLE_RGBA = (0.78, 0.72, 0.62, 1.0)
SERVO_MAX_FORCE = 20.0  # N: a compliant wrist; a push this hard on the peg stays under the grasp's friction
SLIDE_KP = 300.0
SLIDE_KV = 25.0


@dataclass(frozen=True)
class Dynamics:
    """What differs between the task's versions at the peg's contacts (Gymnasium's rule: changed
    dynamics, new version). `docs/design-notes.md` ("Insertion-v1") has the measurements."""

    version: str
    holder_wall_thickness: float | None  # every holder's walls this thick (a broad landing block), or each style's own
    # Peg-holder contacts as explicit pairs with this sliding friction and this friction solref
    # (time constant, damping ratio): a longer time constant damps slip less, so a pressed peg creeps
    # along the holder under a sideways pull, while the grasp keeps the global, hard friction.
    # None: dynamic contacts with the geoms' own friction (the larger of the two, 1.0).
    holder_friction: tuple[float, tuple[float, float]] | None
    workspace_floor: float  # gripper z at the action -1: how far below the inserted pose it can push


V0 = Dynamics("v0", holder_wall_thickness=None, holder_friction=None, workspace_floor=0.02)
V1 = Dynamics("v1", holder_wall_thickness=35e-3, holder_friction=(0.3, (0.1, 1.0)), workspace_floor=0.034)
DYNAMICS = {d.version: d for d in (V0, V1)}
PLINTH_MARGIN = 16e-3  # a raised holder's plinth reaches this far beyond its walls


@dataclass(frozen=True)
class SceneNames:
    gripper_joints: tuple[str, str, str] = ("grip_x", "grip_y", "grip_z")
    finger_joints: tuple[str, str] = ("finger_right", "finger_left")
    pads: tuple[str, str] = ("pad_right", "pad_left")  # reference order: right, then left
    taxels: tuple[str, str] = ("taxels_right", "taxels_left")
    sensors: tuple[str, str] = ("tactile_right", "tactile_left")


NAMES = SceneNames()


def peg_body(shape: str) -> str:
    return f"peg_{shape}"


def holder_body(shape: str, style: str) -> str:
    return f"holder_{shape}_{style}"


def wall_quat(yaw: float, tilt: float) -> list[float]:
    """Yaw about z, then tilt about the box's own x axis (along its edge)."""
    out, q_yaw, q_tilt = np.zeros(4), np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(q_yaw, [0.0, 0.0, 1.0], yaw)
    mujoco.mju_axisAngle2Quat(q_tilt, [1.0, 0.0, 0.0], tilt)
    mujoco.mju_mulQuat(out, q_yaw, q_tilt)
    return out.tolist()


def holder_styles(dynamics: Dynamics = V0) -> dict:
    """The holder styles as this version builds them (v1: every wall `holder_wall_thickness` thick)."""
    if dynamics.holder_wall_thickness is None:
        return dict(HOLDER_STYLES)
    return {k: replace(v, wall_thickness=dynamics.holder_wall_thickness) for k, v in HOLDER_STYLES.items()}


def build_spec(image_size: int = 64, dynamics: Dynamics = V0) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.modelname = "m3l_insertion"
    spec.option.timestep = 0.002
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC  # tactile.py reads efc_force in contact frames
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.noslip_iterations = 0
    # Harder friction in the grasp: with MuJoCo's default impratio 1 a held peg pressed on the table
    # with 7 N crept 2.4 mm up the pads in 0.6 s; with 10, 0.6 mm (and the step is no slower).
    spec.option.impratio = 10.0
    configure_fast_visuals(spec, image_size, image_size)
    spec.default.geom.solref = [0.01, 1.0]  # stiffer than MuJoCo's default: light parts, mm clearances
    add_taxel_plate(spec)

    world = spec.worldbody
    world.add_light(name="sun", pos=[0.2, -0.3, 1.0], dir=[-0.2, 0.3, -1.0], castshadow=False,
                    diffuse=[0.6, 0.6, 0.6], specular=[0.1, 0.1, 0.1])
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5, 0.5, 0.02], pos=[0, 0, -0.02],
                   rgba=TABLE_RGBA, friction=[1.0, 0.005, 0.0001])
    pos, quat = DEFAULT_CAMERA.pos_quat()
    world.add_camera(name=CAMERA, pos=pos.tolist(), quat=quat.tolist(), fovy=45.0)

    gripper = world.add_body(name="gripper", gravcomp=1.0)
    for name, axis in zip(NAMES.gripper_joints, np.eye(3)):
        gripper.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist(),
                          range=[-0.3, 0.3] if name != "grip_z" else [0.0, 0.4], armature=0.05)
    add_hand(gripper, spec)
    for name in NAMES.gripper_joints:
        add_position_servo(spec, name, SLIDE_KP, SLIDE_KV, max_force=SERVO_MAX_FORCE)
    add_finger_actuators(spec)

    for i, shape in enumerate(PEG_SHAPES.values()):
        body = world.add_body(name=peg_body(shape.name), pos=[1.0 + 0.1 * i, 1.0, 0.1])
        body.add_freejoint(name=peg_body(shape.name))
        common = dict(name=peg_body(shape.name), rgba=PEG_RGBA, mass=0.03, friction=[1.0, 0.01, 0.0001], condim=4)
        if shape.is_box:
            hx, hy = shape.half_extent
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, hy, PEG_LENGTH / 2],
                          pos=[0, 0, PEG_LENGTH / 2], **common)
        else:
            mesh = spec.add_mesh(name=f"prism_{shape.name}")
            ring = shape.polygon
            mesh.uservert = np.concatenate([
                np.column_stack([ring, np.zeros(len(ring))]),
                np.column_stack([ring, np.full(len(ring), PEG_LENGTH)]),
            ]).flatten().tolist()
            mesh.needsdf = True  # the tactile sensor samples depth through the mesh's SDF
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, **common)

    styles = holder_styles(dynamics)
    for i, shape in enumerate(PEG_SHAPES.values()):
        for j, style in enumerate(styles.values()):
            body = world.add_body(name=holder_body(shape.name, style.name), pos=[-2.0 - 0.3 * j, 0.3 * i, 0])
            for k, wall in enumerate(hole_walls(shape, style)):
                body.add_geom(name=f"{body.name}_wall{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                              size=wall.half_size.tolist(), pos=wall.centre.tolist(),
                              quat=wall_quat(wall.yaw, wall.tilt), rgba=style.rgba,
                              friction=[0.6, 0.005, 0.0001])
            if style.base_height > 0:
                reach = float(np.abs(shape.polygon).max()) + style.wall_thickness + PLINTH_MARGIN
                body.add_geom(name=f"{body.name}_base", type=mujoco.mjtGeom.mjGEOM_BOX,
                              size=[reach, reach, style.base_height / 2], pos=[0, 0, style.base_height / 2],
                              rgba=style.rgba, friction=[0.6, 0.005, 0.0001])
    if dynamics.holder_friction is not None:
        _add_holder_pairs(spec, styles, *dynamics.holder_friction)
    return spec


def _add_holder_pairs(spec: mujoco.MjSpec, styles: dict, friction: float, solreffriction) -> None:
    """Each peg against each geom of its own holders as an explicit pair (the body pair's dynamic
    contacts excluded). `impratio` and the cone are global and the grasp needs them hard, so the
    holder's slipperiness lives here, per pair."""
    for shape in PEG_SHAPES:
        peg = peg_body(shape)
        for style in styles:
            holder = holder_body(shape, style)
            spec.add_exclude(bodyname1=peg, bodyname2=holder)
            for geom in spec.body(holder).geoms:
                spec.add_pair(geomname1=peg, geomname2=geom.name, condim=4,
                              friction=[friction, friction, 0.005, 0.0001, 0.0001],
                              solref=list(spec.default.geom.solref), solreffriction=list(solreffriction))


def build_model(image_size: int = 64, dynamics: Dynamics = V0) -> mujoco.MjModel:
    return build_spec(image_size, dynamics).compile()
