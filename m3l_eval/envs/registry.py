"""The task registry: gymnasium ids plus what the CLI and protocols need to know about each task."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from gymnasium.envs.registration import register


@dataclass(frozen=True)
class ResetRole:
    """The reset option that plays one role of the evaluation's scene factors on a task (e.g. the
    colour role is insertion's `peg_rgba`), and the named values the role offers there (colours by
    name -> RGBA, object sets, placements)."""

    option: str
    choices: Mapping | tuple = ()


def _camera_only() -> dict[str, ResetRole]:
    return {"camera": ResetRole("camera")}


@dataclass(frozen=True)
class TaskSpec:
    name: str  # short name used on the command line and in protocols, e.g. "insertion"
    env_id: str  # gymnasium id, e.g. "m3l_eval/Insertion-v0"
    entry_point: str
    max_episode_steps: int
    description: str
    factors: dict[str, str] = field(default_factory=dict)  # reset option -> what it accepts
    # Role -> the reset option that plays it, for the scene factors (`m3l_eval.perturb.scene_factors`):
    # "camera" (takes pose offsets), "colour" (an RGBA; choices: named colours, "train" among them),
    # "object_set" and "placement" (choices: their names). A factor of a role the task lacks is refused.
    reset_roles: dict[str, ResetRole] = field(default_factory=_camera_only)
    # Versions of one task (their physics differ, so they are separate tasks): the family's name and
    # this version's number, so figures can take the newest version without naming each one.
    family: str = ""  # default: the task's own name
    version: int = 0

    def __post_init__(self):
        if not self.family:
            object.__setattr__(self, "family", self.name)

    def role(self, name: str) -> ResetRole | None:
        """The reset option playing role `name` on this task, or None."""
        return self.reset_roles.get(name)


TASKS: dict[str, TaskSpec] = {}


class UnknownTaskError(KeyError):
    def __str__(self) -> str:
        return self.args[0]


def register_task(spec: TaskSpec) -> TaskSpec:
    if spec.name in TASKS:
        raise ValueError(f"task {spec.name!r} is registered twice")
    TASKS[spec.name] = spec
    register(id=spec.env_id, entry_point=spec.entry_point, max_episode_steps=spec.max_episode_steps)
    return spec


def task_versions(family: str) -> tuple[str, ...]:
    """The registered tasks of a family, newest version first."""
    return tuple(s.name for s in sorted(TASKS.values(), key=lambda s: -s.version) if s.family == family)


def get_task(name: str) -> TaskSpec:
    """Look a task up by short name or gymnasium id."""
    for spec in TASKS.values():
        if name in (spec.name, spec.env_id):
            return spec
    available = ", ".join(f"{s.name} ({s.env_id})" for s in TASKS.values())
    raise UnknownTaskError(f"unknown task {name!r}; available: {available}")
