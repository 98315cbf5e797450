"""Adding a factor is one file plus its registration: a module of your own, installed in the
`m3l_eval.factors` entry-point group, is found by the registry, runs in a protocol, and the report
reads its meaning (unit, ticks, severity) from it. A scene factor with a new reset role needs only
a task that maps the role to one of its reset options."""

import importlib
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from m3l_eval.envs import TASKS, ResetRole, TaskSpec, get_task, register_task
from m3l_eval.evaluate import ProtocolError
from m3l_eval.evaluate.episodes import Chunk, run_chunk
from m3l_eval.perturb import FACTORS, discover_factors
from m3l_eval.perturb.base import PLUGIN_FAILURES
from m3l_eval.report.analysis import analyse
from m3l_eval.store import ResultsStore

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "report"))
from simstore import fill_store  # noqa: E402

GAMMA_MODULE = '''
from m3l_eval.perturb.base import STAGE_NOISE, Factor, ObservationPerturbation, as_number, register_factor


@register_factor("test_gamma")
class ImageGamma(Factor):
    """Raises the image to a power: a brightness shift the policy cannot undo."""

    stage = STAGE_NOISE
    modalities = frozenset({"image"})
    default_level = 1.0
    unit = "image gamma"

    def check_level(self, level):
        return as_number(level, "test_gamma level", minimum=0.01)

    def curve_ticks(self, level, x):
        return f"gamma {x:g}", ""

    def perturbation(self, level, episode_seed):
        gamma = self.check_level(level)
        return None if gamma == 1.0 else _Gamma(gamma)


class _Gamma(ObservationPerturbation):
    def __init__(self, gamma):
        self.gamma = gamma

    def apply(self, obs):
        return {**obs, "image": (obs["image"] ** self.gamma).astype("float32")}
'''

TINT_MODULE = '''
from m3l_eval.perturb.base import FactorError, register_factor
from m3l_eval.perturb.scene_factors import SceneFactor


@register_factor("test_tint")
class Tint(SceneFactor):
    """A named tint of whatever object the task's "tint" role colours."""

    role = "tint"
    modalities = frozenset({"image"})
    default_level = "none"

    def check_level_for_task(self, level, task):
        if level != "none" and level not in self.reset_role(task).choices:
            raise FactorError(f"task {task!r} has no tint {level!r}")

    def option_targets(self, level):
        return frozenset({"tint"})

    def reset_options(self, level, task):
        return {} if level == "none" else {self.reset_role(task).option: list(self.reset_role(task).choices[level])}
'''


def _install_plugin(root: Path, monkeypatch, module: str, factor: str, source: str) -> None:
    """`module` as an installed distribution's factor plugin: the module file and a dist-info
    naming it in the m3l_eval.factors group, on sys.path."""
    (root / f"{module}.py").write_text(source)
    info = root / f"{module}-0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 0\n")
    (info / "entry_points.txt").write_text(f"[m3l_eval.factors]\n{factor} = {module}\n")
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    added = []

    def install(module, factor, source):
        _install_plugin(tmp_path, monkeypatch, module, factor, source)
        added.append((module, factor))
        discover_factors()

    yield install
    for module, factor in added:
        FACTORS.pop(factor, None)
        PLUGIN_FAILURES.pop(factor, None)
        sys.modules.pop(module, None)


@pytest.fixture
def tint_task():
    """A test-only insertion task that offers the new "tint" role on its peg colour option."""
    base = get_task("insertion_v1")
    spec = TaskSpec(name="insertion_tint", env_id="m3l_eval/InsertionTint-v0", entry_point=base.entry_point,
                    max_episode_steps=base.max_episode_steps, description="test-only: insertion with a tint role",
                    factors=base.factors,
                    reset_roles={**base.reset_roles, "tint": ResetRole("peg_rgba", {"red": (0.9, 0.1, 0.1, 1.0)})})
    register_task(spec)
    yield spec
    TASKS.pop(spec.name)
    gym.envs.registration.registry.pop(spec.env_id)


def _later_obs(protocol, cell, task, recorder_loader, tmp_path, step=30):
    from m3l_eval.evaluate import episodes as runner

    path = tmp_path / "p.recorder"
    path.write_text("")
    runner._cached_policy.cache_clear()
    run_chunk(Chunk(str(path), task, protocol, cell, protocol.seeds))
    return recorder_loader[-1].seen[step]


def test_an_installed_observation_factor_runs_and_the_report_reads_its_meaning(plugin, make_protocol,
                                                                              recorder_loader, tmp_path):
    plugin("m3l_test_gamma", "test_gamma", GAMMA_MODULE)
    assert "test_gamma" in FACTORS
    protocol = make_protocol({"gamma": {"factor": "test_gamma", "levels": [1.0, 2.0]}}, episodes=1)
    assert [c.key for c in protocol.cells] == ["{}", '{"gamma":2.0}']
    clean = _later_obs(protocol, protocol.cells[0], "insertion", recorder_loader, tmp_path)
    dark = _later_obs(protocol, protocol.cells[1], "insertion", recorder_loader, tmp_path)
    assert np.allclose(dark["image"], clean["image"] ** 2.0)
    assert np.array_equal(dark["tactile"], clean["tactile"])

    text = 'name = "gammas"\ntask = "insertion"\n[axes.gamma]\nfactor = "test_gamma"\nlevels = [1.0, 0.5, 2.0]\n'
    cells = {"{}": ("clean", "1.0"), '{"gamma":0.5}': ("gamma", "0.5"), '{"gamma":2.0}': ("gamma", "2.0")}
    path = tmp_path / "gamma.sqlite"
    fill_store(path, {"m3l": {"{}": 0.9, '{"gamma":0.5}': 0.6, '{"gamma":2.0}': 0.3}}, episodes=20,
               protocol_text=text, protocol="gammas", cells=cells)
    with ResultsStore(path) as store:
        a = analyse(store.episodes(), store.runs())
    assert set(a.points["unit"]) == {"image gamma"}
    assert set(a.points["tick"]) == {"gamma 0.5", "gamma 1", "gamma 2"}
    assert set(a.curves["side"]) == {"-", "+"}  # severities on both sides of the clean 1.0
    assert a.points["variance"].isna().all()  # not a standard deviation: no variance axis


def test_a_scene_factor_with_a_new_role_reaches_the_task_that_maps_it(plugin, tint_task, make_protocol,
                                                                     recorder_loader, tmp_path):
    plugin("m3l_test_tint", "test_tint", TINT_MODULE)
    axes = {"tint": {"factor": "test_tint", "levels": ["none", "red"]}}
    protocol = make_protocol(axes, episodes=1, task=tint_task.name)
    assert protocol.reset_options(protocol.cells[1], tint_task.name) == {"peg_rgba": [0.9, 0.1, 0.1, 1.0]}
    clean = _later_obs(protocol, protocol.cells[0], tint_task.name, recorder_loader, tmp_path, step=0)
    tinted = _later_obs(protocol, protocol.cells[1], tint_task.name, recorder_loader, tmp_path, step=0)
    assert not np.array_equal(clean["image"], tinted["image"])
    with pytest.raises(ProtocolError, match="does not apply to task 'insertion_v1' \\(it has no tint option\\)"):
        make_protocol(axes, task="insertion_v1")


def test_a_plugin_that_fails_to_import_is_named_where_its_factor_is_asked_for(plugin, make_protocol):
    plugin("m3l_test_broken", "test_broken", "raise RuntimeError('half-written plugin')\n")
    with pytest.raises(ProtocolError, match="factor plugin 'test_broken' failed to import .*half-written plugin"):
        make_protocol({"a": {"factor": "test_broken", "levels": [1]}})
    assert "gaussian_noise" in FACTORS  # the other factors are still registered
