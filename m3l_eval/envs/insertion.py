"""`m3l_eval/Insertion-v1` (and `-v0`): visuo-tactile peg insertion with a two-finger gripper.

v1 changes the peg's contacts with the holder so that a peg pressed down beside the hole still
slides toward it, as in the authors' environment: a broad landing block around the hole (35 mm
walls), soft, low friction on the peg-holder pairs (0.3) and a light press (the target's floor
10 mm below the inserted pose). v0 stays as it was, so its policies and stores keep their meaning.

Action: Box(-1, 1, (3,)), the absolute xyz target of the gripper, mapped linearly to the workspace.
Observation: `image` uint8 (64, 64, 3) from the camera `scene_cam`; `tactile` float32 (6, 32, 32),
the right then the left fingertip pad, channels (shear x, shear y, normal), sign-log scaled.
Reward: -log(100 d + 1), d the distance (m) from the peg to its inserted pose, plus SUCCESS_BONUS
when d < 4 mm, which ends the episode. 300 steps per episode (TimeLimit at registration).

Reset options (factors), echoed in the reset's info["factors"] with the episode's hole offset and start:
  peg      a peg name, or the set "train" (default) or "heldout"
  holder   "holder1" | "holder2" | "holder3", or "any" (default)
  camera   {"azimuth": deg, "elevation": deg, "distance": factor, "lookat": [dx, dy, dz]} offsets
  peg_rgba [r, g, b, a] in [0, 1] (default the training orange)

A reset restores a grasp settled once per peg and then shifts gripper and peg to the episode's start,
so it costs a few milliseconds instead of a scripted grasp.
"""

from __future__ import annotations

import copy
import functools

import mujoco
import numpy as np
from gymnasium import spaces

from m3l_eval.envs import insertion_scene as scene
from m3l_eval.envs.camera import perturbed_pose
from m3l_eval.envs.options import as_rgba, check_keys, choose_name
from m3l_eval.envs.pegs import HELDOUT_PEGS, HOLDER_STYLES, PEG_LENGTH, PEG_SHAPES, TRAIN_PEGS
from m3l_eval.envs.base import TactileTaskEnv
from m3l_eval.envs.rendering import HIDDEN_GROUP
from m3l_eval.envs.tactile import TactilePad, read_pads

SUCCESS_DISTANCE = 4e-3
SUCCESS_BONUS = 1000.0
FRAME_SKIP = 3  # physics steps per action (the reference's skip_frame=2 as passed by M3L)
HOLE_OFFSET_RANGE = (0.0, 0.05)  # x and y of the hole, as in the reference
START_RANGE = (-0.1, 0.1)  # x and y of the gripper at the start, as in the reference
START_HEIGHT = 0.13  # gripper z at the start: the peg's tip ~45 mm above the tallest holder
WORKSPACE_LOW = np.array([-0.15, -0.15, scene.V0.workspace_floor])  # v0's; an env's own is `workspace_low`
WORKSPACE_HIGH = np.array([0.20, 0.20, 0.17])
PEG_SETS = {"train": TRAIN_PEGS, "heldout": HELDOUT_PEGS}
HOLDER_SETS = {"any": tuple(HOLDER_STYLES)}
# The peg's training colour and colours never seen in training, for colour-generalization tests.
PEG_COLOURS = {
    "train": scene.PEG_RGBA,
    "blue": (0.15, 0.35, 0.85, 1.0),
    "green": (0.20, 0.65, 0.25, 1.0),
    "purple": (0.55, 0.25, 0.70, 1.0),
    "white": (0.92, 0.92, 0.92, 1.0),
}
_SENSOR_OFF = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
OPTION_KEYS = ("peg", "holder", "camera", "peg_rgba")
STATE_SIZE = 23
FACTORS = {
    "peg": f"a peg name {list(PEG_SHAPES)}, or a set {list(PEG_SETS)} (default 'train')",
    "holder": f"{list(HOLDER_STYLES)} or 'any' (default)",
    "camera": "{azimuth: deg, elevation: deg, distance: factor > 0, lookat: [dx, dy, dz] m}, offsets from the default view",
    "peg_rgba": f"[r, g, b, a] in [0, 1] (default {list(scene.PEG_RGBA)})",
}


def action_for_target(gripper_target, low=WORKSPACE_LOW, high=WORKSPACE_HIGH) -> np.ndarray:
    """The action in [-1, 1]^3 whose servo target is `gripper_target` in the workspace [low, high] (v0's by default)."""
    return np.clip(2.0 * (np.asarray(gripper_target) - low) / (high - low) - 1.0, -1.0, 1.0).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _compiled_model(image_size: int, version: str) -> mujoco.MjModel:
    return scene.build_model(image_size, scene.DYNAMICS[version])


class InsertionEnv(TactileTaskEnv):
    """`m3l_eval/Insertion-v0`; `InsertionV1Env` is v1."""

    camera_name = scene.CAMERA
    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / (0.002 * FRAME_SKIP)))}
    dynamics = scene.V0

    def __init__(self, image_size: int = 64, obs_keys=("image", "tactile"), render_mode: str | None = None):
        self._setup(_compiled_model(int(image_size), self.dynamics.version), image_size, obs_keys, render_mode)
        self.workspace_low = np.array([*WORKSPACE_LOW[:2], self.dynamics.workspace_floor])
        self.workspace_high = WORKSPACE_HIGH.copy()
        self.holder_styles = scene.holder_styles(self.dynamics)
        m = self.model
        self._grip_qpos = np.array([m.joint(n).qposadr[0] for n in scene.NAMES.gripper_joints])
        self._grip_dof = np.array([m.joint(n).dofadr[0] for n in scene.NAMES.gripper_joints])
        self._grip_act = np.array([m.actuator(f"act_{n}").id for n in scene.NAMES.gripper_joints])
        self._finger_act = np.array([m.actuator(f"act_finger_{s}").id for s in ("right", "left")])
        self._finger_qpos = m.joint("finger_left").qposadr[0]
        self._peg_body = {n: m.body(scene.peg_body(n)).id for n in PEG_SHAPES}
        self._peg_geom = {n: m.geom(scene.peg_body(n)).id for n in PEG_SHAPES}
        self._peg_qpos = {n: m.joint(scene.peg_body(n)).qposadr[0] for n in PEG_SHAPES}
        self._peg_dof = {n: m.joint(scene.peg_body(n)).dofadr[0] for n in PEG_SHAPES}
        self._holder_body = {(p, h): m.body(scene.holder_body(p, h)).id for p in PEG_SHAPES for h in HOLDER_STYLES}
        self._holder_geoms = {
            key: np.nonzero(m.geom_bodyid == body)[0] for key, body in self._holder_body.items()
        }
        self._parked_holder_pos = {key: m.body_pos[b].copy() for key, b in self._holder_body.items()}
        self._parked_peg_qpos = {n: self.data.qpos[a: a + 7].copy() for n, a in self._peg_qpos.items()}
        self._camera_id = m.camera(scene.CAMERA).id
        self.pads = [
            TactilePad(m, sensor, pad, taxels, normal_in_body=[0, -sign, 0], up_in_body=[0, 0, 1])
            for sensor, pad, taxels, sign in zip(scene.NAMES.sensors, scene.NAMES.pads, scene.NAMES.taxels, (-1, 1))
        ]
        self._settled: dict[str, np.ndarray] = {}
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION

        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        obs_spaces = {
            "image": spaces.Box(0, 255, shape=(self.image_size, self.image_size, 3), dtype=np.uint8),
            "tactile": spaces.Box(-np.inf, np.inf, shape=(6, scene.TAXEL_RESOLUTION, scene.TAXEL_RESOLUTION),
                                  dtype=np.float32),
            "state": spaces.Box(-np.inf, np.inf, shape=(STATE_SIZE,), dtype=np.float32),
        }
        self.observation_space = spaces.Dict({k: obs_spaces[k] for k in self.obs_keys})
        self.peg = TRAIN_PEGS[0]
        self.holder = "holder1"
        self.target = np.zeros(3)
        self._factors: dict = {}

    # ---- scene configuration -------------------------------------------------------------------
    def _activate(self, peg: str, holder: str, hole_xy: np.ndarray) -> None:
        m = self.model
        for name, body in self._peg_body.items():
            active = name == peg
            g = self._peg_geom[name]
            m.geom_contype[g] = m.geom_conaffinity[g] = 1 if active else 0
            m.geom_group[g] = 0 if active else HIDDEN_GROUP
            m.body_gravcomp[body] = 0.0 if active else 1.0
        for key, body in self._holder_body.items():
            active = key == (peg, holder)
            m.body_pos[body] = (hole_xy[0], hole_xy[1], 0.0) if active else self._parked_holder_pos[key]
            m.geom_group[self._holder_geoms[key]] = 0 if active else HIDDEN_GROUP

    def _settle_grasp(self, peg: str) -> np.ndarray:
        """Close the fingers on the peg once, let it settle under gravity, and keep that state."""
        m, d = self.model, self.data
        self._activate(peg, "holder1", np.array([-5.0, -5.0]))
        mujoco.mj_resetData(m, d)
        half_y = PEG_SHAPES[peg].half_extent[1]
        d.qpos[self._grip_qpos] = (0.0, 0.0, START_HEIGHT)
        d.qpos[self._finger_qpos] = d.qpos[m.joint("finger_right").qposadr[0]] = half_y + 4e-3
        d.ctrl[self._grip_act] = (0.0, 0.0, START_HEIGHT)
        d.ctrl[self._finger_act] = 1.0
        a = self._peg_qpos[peg]
        d.qpos[a: a + 3] = (0.0, 0.0, START_HEIGHT + scene.PAD_HALF - PEG_LENGTH)
        d.qpos[a + 3: a + 7] = (1.0, 0.0, 0.0, 0.0)
        body = self._peg_body[peg]
        m.body_gravcomp[body] = 1.0  # float while the fingers close, then let gravity load the grasp
        mujoco.mj_step(m, d, nstep=150)
        m.body_gravcomp[body] = 0.0
        mujoco.mj_step(m, d, nstep=350)
        d.time = 0.0
        state = np.empty(mujoco.mj_stateSize(m, self._state_spec))
        mujoco.mj_getState(m, d, state, self._state_spec)
        return state

    def _resolve_options(self, options: dict, u_peg: float, u_holder: float):
        check_keys(options, OPTION_KEYS)
        peg = choose_name(options.get("peg", "train"), u_peg, PEG_SETS, "peg")
        holder = choose_name(options.get("holder", "any"), u_holder, HOLDER_SETS, "holder")
        pose, camera_echo = perturbed_pose(scene.DEFAULT_CAMERA, options.get("camera"))
        rgba = as_rgba(options.get("peg_rgba", scene.PEG_RGBA), "peg_rgba")
        return peg, holder, pose, camera_echo, rgba

    # ---- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        # Always the same draws in the same order, so options never shift an episode's randomness.
        u_peg, u_holder = rng.random(2)
        hole_xy = rng.uniform(*HOLE_OFFSET_RANGE, size=2)
        start_xy = rng.uniform(*START_RANGE, size=2)
        peg, holder, pose, camera_echo, rgba = self._resolve_options(dict(options or {}), u_peg, u_holder)

        if peg not in self._settled:
            self._settled[peg] = self._settle_grasp(peg)
        m, d = self.model, self.data
        self._activate(peg, holder, hole_xy)
        m.geom_rgba[self._peg_geom[peg]] = rgba
        m.cam_pos[self._camera_id], m.cam_quat[self._camera_id] = pose.pos_quat()

        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, self._settled[peg], self._state_spec)
        d.qpos[self._grip_qpos[:2]] += start_xy
        d.qpos[self._peg_qpos[peg]: self._peg_qpos[peg] + 2] += start_xy
        d.ctrl[self._grip_act[:2]] += start_xy  # the settled servo targets, shifted with the gripper
        mujoco.mj_forward(m, d)

        self.peg, self.holder = peg, holder
        self.target = np.array([hole_xy[0], hole_xy[1], HOLDER_STYLES[holder].base_height])
        self._factors = {"peg": peg, "holder": holder, "camera": camera_echo, "peg_rgba": rgba.tolist(),
                         "hole_offset": hole_xy.tolist(), "start_xy": start_xy.tolist()}
        info = self._info(self._distance())
        info["factors"] = copy.deepcopy(self._factors)  # the values used, echoed once per episode
        return self._observation(), info

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1.0, 1.0)
        m, d = self.model, self.data
        d.ctrl[self._grip_act] = self.target_for_action(action)
        # Sensors are only read after the last physics step of the action: skip them before it.
        m.opt.disableflags |= _SENSOR_OFF
        mujoco.mj_step(m, d, nstep=FRAME_SKIP - 1)
        m.opt.disableflags &= ~_SENSOR_OFF
        mujoco.mj_step(m, d)
        distance = self._distance()
        success = distance < SUCCESS_DISTANCE
        reward = -np.log(100.0 * distance + 1.0) + (SUCCESS_BONUS if success else 0.0)
        return self._observation(), float(reward), bool(success), False, self._info(distance)

    # ---- the action's map to gripper targets ----------------------------------------------------
    def target_for_action(self, action: np.ndarray) -> np.ndarray:
        """The gripper's xyz servo target for an action in [-1, 1]^3."""
        return self.workspace_low + (np.asarray(action) + 1.0) / 2.0 * (self.workspace_high - self.workspace_low)

    def action_for_target(self, gripper_target: np.ndarray) -> np.ndarray:
        """The action whose servo target is `gripper_target`, clipped to the workspace."""
        return action_for_target(gripper_target, self.workspace_low, self.workspace_high)

    # ---- read-outs -------------------------------------------------------------------------------
    def peg_position(self) -> np.ndarray:
        return self.data.xpos[self._peg_body[self.peg]].copy()

    def gripper_position(self) -> np.ndarray:
        return self.data.qpos[self._grip_qpos].copy()

    def _distance(self) -> float:
        return float(np.linalg.norm(self.peg_position() - self.target))


    def tactile(self) -> np.ndarray:
        return read_pads(self.pads, self.data)

    def state(self) -> np.ndarray:
        d = self.data
        a, v = self._peg_qpos[self.peg], self._peg_dof[self.peg]
        return np.concatenate([
            d.qpos[self._grip_qpos], d.qvel[self._grip_dof], [d.qpos[self._finger_qpos]],
            d.qpos[a: a + 7], d.qvel[v: v + 6], self.target,
        ]).astype(np.float32)


    def _info(self, distance: float) -> dict:
        return {"is_success": distance < SUCCESS_DISTANCE, "distance": distance}


class InsertionV1Env(InsertionEnv):
    """`m3l_eval/Insertion-v1`: a pressed peg slides on a broad holder block toward the hole."""

    dynamics = scene.V1
