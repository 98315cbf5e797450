"""MuJoCo tasks, registered with gymnasium on import (ids under the `m3l_eval/` namespace)."""

import warnings

from m3l_eval.envs.door import DOOR_COLOURS as _DOOR_COLOURS
from m3l_eval.envs.door import FACTORS as _DOOR_FACTORS
from m3l_eval.envs.door import PLACEMENTS as _DOOR_PLACEMENTS
from m3l_eval.envs.hand import COLOURS as _HAND_COLOURS
from m3l_eval.envs.hand import FACTORS as _HAND_FACTORS
from m3l_eval.envs.insertion import FACTORS as _INSERTION_FACTORS
from m3l_eval.envs.insertion import PEG_COLOURS as _PEG_COLOURS
from m3l_eval.envs.insertion import PEG_SETS as _PEG_SETS
from m3l_eval.envs.registry import (TASKS, ResetRole, TaskSpec, UnknownTaskError, get_task, register_task,
                                    task_versions)

# Insertion-v0 is kept on purpose (its policies and stores keep their meaning), so Gymnasium's
# "out of date, consider v1" notice on every make would only be noise, and it broke the CLI's
# one-line errors; `m3l-eval envs` says which version is current. (Filtered after gymnasium's
# import, which installs filters of its own.)
warnings.filterwarnings("ignore", message=r".*m3l_eval/Insertion-v0 is out of date")

# What both insertion versions share: only their contacts differ.
_INSERTION = dict(family="insertion", max_episode_steps=300, factors=_INSERTION_FACTORS,
                  reset_roles={"camera": ResetRole("camera"), "colour": ResetRole("peg_rgba", _PEG_COLOURS),
                               "object_set": ResetRole("peg", tuple(_PEG_SETS))})

register_task(TaskSpec(
    name="insertion",
    env_id="m3l_eval/Insertion-v0",
    entry_point="m3l_eval.envs.insertion:InsertionEnv",
    description="(v0, kept so its policies and stores keep their meaning; new work uses insertion_v1) Insert a peg held by friction in a two-finger tactile gripper into a matching hole "
                "(1.5 mm clearance per side, 3 mm chamfer); 6 training and 3 held-out peg shapes, 3 holders.",
    **_INSERTION,
))

register_task(TaskSpec(
    name="insertion_v1",
    env_id="m3l_eval/Insertion-v1",
    entry_point="m3l_eval.envs.insertion:InsertionV1Env",
    version=1,
    description="Insertion with v1 contacts (the default since v1 shipped): a peg pressed down beside the hole "
                "still slides toward it on a broad holder block (35 mm walls, soft friction 0.3, a light press).",
    **_INSERTION,
))

register_task(TaskSpec(
    name="door",
    env_id="m3l_eval/Door-v0",
    entry_point="m3l_eval.envs.door:DoorEnv",
    max_episode_steps=300,
    description="Press down the lever handle of a latched door, held by friction in a two-finger tactile "
                "gripper, until the latch releases, then pull the door open past 0.3 rad without losing the handle.",
    factors=_DOOR_FACTORS,
    reset_roles={"camera": ResetRole("camera"), "colour": ResetRole("door_rgba", _DOOR_COLOURS),
                 "placement": ResetRole("placement", tuple(_DOOR_PLACEMENTS))},
))

_TARGET = "a fixed orientation (2.0 rad about -z) to within 0.1 rad"
for _task, _id, _cls, _goal in (
    ("cube", "m3l_eval/HandCube-v0", "HandCubeEnv", f"Rotate a textured 5 cm cube (the reference's block) to {_TARGET}"),
    ("egg", "m3l_eval/HandEgg-v0", "HandEggEnv", f"Rotate a textured egg (ellipsoid 3 x 3 x 4 cm) to {_TARGET}"),
    ("pen", "m3l_eval/HandPen-v0", "HandPenEnv", f"Turn a pen (capsule 8 mm x 10 cm) to {_TARGET}, rotation "
                                                   "about z ignored (the pen's x and y Euler angles to zero)"),
):
    register_task(TaskSpec(
        name=f"hand_{_task}",
        env_id=_id,
        entry_point=f"m3l_eval.envs.hand:{_cls}",
        max_episode_steps=100,
        description=f"{_goal}, in the palm of a Shadow hand (20 joint targets); touch on 17 hand links.",
        factors=_HAND_FACTORS[_task],
        reset_roles={"camera": ResetRole("camera"), "colour": ResetRole("object_rgba", _HAND_COLOURS[_task])},
    ))

__all__ = ["TASKS", "ResetRole", "TaskSpec", "UnknownTaskError", "get_task", "register_task", "task_versions"]
