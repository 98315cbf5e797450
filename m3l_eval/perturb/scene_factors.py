"""Scene factors: forwarded to the task's reset options through the roles its TaskSpec declares.

Each scene factor plays one role (`role`: camera, colour, object_set, placement); a task maps the
roles it offers to its own reset options (`TaskSpec.reset_roles`), so a new scene factor is one
class here (or in its own module) with a role, and the tasks that offer the role name its option.

- `camera_pose`: offsets from the task's default view. A level is a table
  `{ azimuth = deg, elevation = deg, distance = factor, lookat = [dx, dy, dz] }`, or, with the
  parameter `axis`, a single number on that axis.
- `object_colour`: `train` (the training colour), a named held-out colour of the task, or an RGBA.
  How much of the image it changes depends on the task: at 64x64 the insertion peg is mostly
  hidden by the fingers, so a peg colour changes only ~10-20 of 4096 pixels (the door panel ~24 %,
  the pen ~1.6 %): on insertion it is a very weak visual shift.
- `object_set`: the task's object set, e.g. insertion's `train` / `heldout` pegs.
- `door_placement`: the door task's `in_domain` / `generalization` placement ranges.

Named levels (colours, object sets) are checked against the task when the protocol is loaded
(or, for a protocol without a task, when the sweep is planned), never mid-sweep. Scene factors
of one cell merge into one set of reset options; two axes of a cell may not set the same thing
(`option_targets`), e.g. two azimuth offsets.
"""

from __future__ import annotations

from m3l_eval.envs import get_task
from m3l_eval.perturb.base import Factor, FactorError, as_choice, as_number, register_factor

CAMERA_AXES = ("azimuth", "elevation", "distance", "lookat")
_CAMERA_DEFAULT = {"azimuth": 0.0, "elevation": 0.0, "distance": 1.0, "lookat": [0.0, 0.0, 0.0]}


class SceneFactor(Factor):
    """A factor forwarded to the reset option that plays its `role` on the task."""

    kind = "scene"
    role: str = ""

    def reset_role(self, task: str):
        """The task's ResetRole for this factor's role; FactorError if the task has none."""
        spec = get_task(task)
        found = spec.role(self.role)
        if found is None:
            raise FactorError(f"factor {self.name!r} does not apply to task {spec.name!r} (it has no {self.role} option)")
        return found

    def check_task(self, task):
        self.reset_role(task)


def _default_camera(task: str):
    """The task's default orbit-camera pose (its env module's scene.DEFAULT_CAMERA), or None."""
    import importlib

    module = importlib.import_module(get_task(task).entry_point.partition(":")[0])
    return getattr(getattr(module, "scene", None), "DEFAULT_CAMERA", None)


@register_factor("camera_pose")
class CameraPose(SceneFactor):
    role = "camera"
    modalities = frozenset({"image"})  # it changes the rendering only: a policy without images cannot see it
    params_allowed = ("axis",)

    def __init__(self, **params):
        super().__init__(**params)
        self.axis = params.get("axis")
        if self.axis is not None:
            as_choice(self.axis, ("azimuth", "elevation", "distance"), "camera_pose axis")
        self.default_level = 1.0 if self.axis == "distance" else 0.0 if self.axis else {}

    def check_level(self, level):
        if self.axis is not None:  # a number on one axis
            minimum = 1e-6 if self.axis == "distance" else None
            return as_number(level, f"camera_pose {self.axis}", minimum=minimum)
        if not isinstance(level, dict):
            raise FactorError(f"camera_pose level must be a table with keys {list(CAMERA_AXES)} "
                              f"(or set the parameter axis), got {level!r}")
        unknown = set(level) - set(CAMERA_AXES)
        if unknown:
            raise FactorError(f"camera_pose level has unknown key(s) {sorted(unknown)}; use {list(CAMERA_AXES)}")
        out = {}
        for key, value in level.items():
            if key == "lookat":
                if not isinstance(value, (list, tuple)) or len(value) != 3:
                    raise FactorError(f"camera_pose lookat must be 3 numbers, got {value!r}")
                out[key] = [as_number(v, "camera_pose lookat") for v in value]
            else:
                out[key] = as_number(value, f"camera_pose {key}", minimum=1e-6 if key == "distance" else None)
        return out

    def offsets(self, level) -> dict:
        level = self.check_level(level)
        return {self.axis: level} if self.axis is not None else level

    def is_default(self, level) -> bool:
        return {**_CAMERA_DEFAULT, **self.offsets(level)} == _CAMERA_DEFAULT

    def describe(self, level):
        return {**_CAMERA_DEFAULT, **self.offsets(level)}

    def check_level_for_task(self, level, task):
        """The offsets applied to the task's default view, checked as its reset would check them (e.g. an
        elevation offset that takes the camera past the pole), so they fail at load, not mid-sweep."""
        default = _default_camera(task)
        if default is None or self.is_default(level):
            return
        from m3l_eval.envs.camera import perturbed_pose
        from m3l_eval.envs.options import OptionError

        try:
            perturbed_pose(default, self.offsets(level))
        except OptionError as err:
            raise FactorError(f"camera_pose level {level!r} on task {get_task(task).name!r}: {err}") from None

    def option_targets(self, level):
        return frozenset(f"camera {key}" for key in self.offsets(level))

    def reset_options(self, level, task):
        # Only this axis's offsets: the protocol merges the camera options of a cell's axes.
        if self.is_default(level):
            return {}
        return {self.reset_role(task).option: self.offsets(level)}


@register_factor("object_colour")
class ObjectColour(SceneFactor):
    role = "colour"
    modalities = frozenset({"image"})  # it changes the rendering only: a policy without images cannot see it
    default_level = "train"

    def check_level(self, level):
        if isinstance(level, str):
            return level
        if isinstance(level, (list, tuple)) and len(level) == 4:
            return [as_number(v, "object_colour RGBA value", 0.0, 1.0) for v in level]
        raise FactorError(f"object_colour level must be 'train', a named colour or an RGBA list, got {level!r}")

    def rgba(self, level, task: str) -> list[float]:
        level = self.check_level(level)
        if not isinstance(level, str):
            return level
        colours = self.reset_role(task).choices
        if level not in colours:
            raise FactorError(f"task {task!r} has no colour {level!r}; named colours: {sorted(colours)}")
        return list(colours[level])

    def check_level_for_task(self, level, task):
        self.rgba(level, task)

    def option_targets(self, level):
        return frozenset({"object colour"})

    def is_default(self, level) -> bool:
        return self.check_level(level) == "train"

    def describe(self, level):
        return {"colour": self.check_level(level)}

    def reset_options(self, level, task):
        if self.is_default(level):
            return {}
        return {self.reset_role(task).option: self.rgba(level, task)}


@register_factor("object_set")
class ObjectSet(SceneFactor):
    role = "object_set"
    default_level = "train"

    def check_level(self, level):
        if not isinstance(level, str):
            raise FactorError(f"object_set level must be a set name such as 'train' or 'heldout', got {level!r}")
        return level

    def check_level_for_task(self, level, task):
        return as_choice(self.check_level(level), self.reset_role(task).choices,
                         f"object_set level for {get_task(task).name}")

    def option_targets(self, level):
        return frozenset({"object set"})

    def reset_options(self, level, task):
        level = self.check_level_for_task(level, task)
        return {} if level == self.default_level else {self.reset_role(task).option: level}


@register_factor("door_placement")
class DoorPlacement(SceneFactor):
    role = "placement"
    default_level = "in_domain"

    def check_level(self, level):
        return as_choice(level, ("in_domain", "generalization"), "door_placement level")

    def option_targets(self, level):
        return frozenset({"door placement"})

    def reset_options(self, level, task):
        level = self.check_level(level)
        return {} if level == self.default_level else {self.reset_role(task).option: level}
