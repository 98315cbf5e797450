"""The paired gate on a real pixel-and-touch policy: door-m3l-s0 with a bug injected into what it sees.

A `.doorview` file (test-only loader) names the shipped door M3L checkpoint and what is done to
its image before the policy reads it: `none`, `blur` (Gaussian, sigma 6 px: the policy still opens
every door, by other paths) or `upside_down` (rows reversed, as when a renderer's origin is taken
for the wrong corner). Two cells of six episodes each keep it fast (~1 min on 2 busy cores).
"""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.stats import binomtest

from m3l_eval.cli import main
from m3l_eval.evaluate.loading import POLICY_LOADERS, load_policy
from m3l_eval.evaluate.policies import Policy

ROOT = Path(__file__).resolve().parents[2]
CHECKPOINT = ROOT / "policies" / "door-m3l-s0.safetensors"

PROTOCOL = """name = "doorgate"
task = "door"
episodes = 6
first_seed = 91000

[axes.tactile_noise]
factor = "gaussian_noise"
modality = "tactile"
levels = [1.0]
"""


class ImageBugPolicy(Policy):
    def __init__(self, path: Path):
        spec = json.loads(path.read_text())
        self.inner = load_policy(spec["checkpoint"])
        self.view = spec["view"]
        self.info = dataclasses.replace(self.inner.info, digest=f"{self.inner.info.digest}:{self.view}",
                                        source=str(path))

    def bind(self, envs):
        self.inner.bind(envs)

    def act(self, obs, active, deterministic, rngs):
        image = obs["image"]  # (B, F, H, W, 3) float32
        if self.view == "upside_down":
            image = np.ascontiguousarray(image[..., ::-1, :, :])
        elif self.view == "blur":
            image = ndimage.gaussian_filter(image, sigma=(0, 0, 6, 6, 0)).astype(np.float32)
        return self.inner.act({**obs, "image": image}, active, deterministic, rngs)


POLICY_LOADERS[".doorview"] = ImageBugPolicy


def _view(path, view):
    path.write_text(json.dumps({"checkpoint": str(CHECKPOINT), "view": view}))


@pytest.mark.skipif(not CHECKPOINT.is_file(), reason="needs the shipped door M3L checkpoint")
def test_an_injected_image_bug_is_caught_and_an_unchanged_policy_passes(tmp_path, capsys):
    protocol = tmp_path / "doorgate.toml"
    protocol.write_text(PROTOCOL)
    policy = tmp_path / "door-m3l.doorview"
    baseline = tmp_path / "doorgate.json"
    regress = ["regress", "--baseline", str(baseline), "--workers", "1"]
    _view(policy, "none")
    assert main([*regress, "--update", "--protocol", str(protocol), "--policy", str(policy)]) == 0
    written = json.loads(baseline.read_text())
    assert [(c["condition"], c["successes"], c["trials"]) for c in written["cells"]] == [
        ("clean", 6, 6), ("tactile_noise=1", 6, 6)]
    capsys.readouterr()

    # Unchanged: every episode replays bit for bit.
    assert main(regress) == 0
    out = capsys.readouterr().out
    assert "replayed identically (same success, steps and return to the last bit): 12 of 12 episodes" in out
    assert "result: ok (" in out

    # A blurred image changes how the policy moves but not whether it opens the door: the gate
    # passes, and the replay count shows the change.
    _view(policy, "blur")
    assert main(regress) == 0
    out = capsys.readouterr().out
    identical = int(re.search(r"replayed identically .*?: (\d+) of 12 episodes", out).group(1))
    assert identical < 12 and "result: ok (" in out and "changed since the baseline" in out

    # Upside-down images: every door stays shut; both cells fail (6 lost of 6, exact McNemar, Holm).
    _view(policy, "upside_down")
    assert main(regress) == 1
    out = capsys.readouterr().out
    assert "result: FAIL (0 pass, 0 inconclusive, 2 fail)" in out
    raw = binomtest(6, 6, 0.5, alternative="greater").pvalue
    rows = [line for line in out.splitlines() if line.startswith(str(policy))]
    assert len(rows) == 2 and all(f"{raw:.3g}" in r and f"{2 * raw:.3g}" in r and "FAIL" in r for r in rows)
