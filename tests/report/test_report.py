"""The report folder: every promised file, figures embedded in the HTML, significance marked in the
LaTeX only after correction, each figure's CSV equal to the table it draws."""

import base64
import json
import re

import numpy as np
import pandas as pd
import pytest

from m3l_eval.report.build import read_store_frames, write_report
from m3l_eval.store import ResultsStore
from simstore import NOISE_CELLS, NOISE_TOML, fill_store

RATES = {
    "m3l": {"{}": 0.95, '{"vision":0.1}': 0.9, '{"vision":0.2}': 0.6, '{"vision":0.4}': 0.2, '{"pegs":"heldout"}': 0.7},
    "e2e": {"{}": 0.9, '{"vision":0.1}': 0.4, '{"vision":0.2}': 0.2, '{"vision":0.4}': 0.05, '{"pegs":"heldout"}': 0.3},
}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    fill_store(root / "s.sqlite", RATES, seeds_per_method={"m3l": 2, "e2e": 2}, episodes=20, rng=4)
    with ResultsStore(root / "s.sqlite") as store:
        episodes, runs, policies = read_store_frames(store)
    result = write_report(root / "out", episodes, runs, policies, source="s.sqlite",
                          log=lambda _: None)
    return root / "out", result


def test_the_folder_holds_every_promised_file(report):
    out, result = report
    for name in ("README.md", "index.html", "report.json"):
        assert (out / name).is_file()
    for table in ("cells", "paired", "methods", "curves", "curve_points"):
        assert (out / "tables" / f"{table}.csv").is_file()
    for table in ("cells", "paired", "methods", "curves"):
        assert (out / "tables" / f"{table}_simnoise_insertion.tex").is_file()
    names = {f.name for f in result.figures}
    assert names == {"curves_simnoise_insertion", "heatmap_simnoise_insertion", "generalization_simnoise_insertion",
                     "examples_simnoise_insertion"}
    for name in names:
        for ext in ("png", "pdf", "csv"):
            path = out / "figures" / f"{name}.{ext}"
            assert path.is_file() and path.stat().st_size > 0, path
        assert (out / "figures" / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / "figures" / f"{name}.pdf").read_bytes()[:5] == b"%PDF-"
    meta = json.loads((out / "report.json").read_text())
    assert set(meta["figures"]) == names and "tables/cells.csv" in meta["files"]


def test_html_embeds_every_figure_and_markdown_links_resolve(report):
    out, result = report
    html = (out / "index.html").read_text()
    embedded = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", html)
    assert len(embedded) == len(result.figures)
    files = {(out / "figures" / f"{f.name}.png").read_bytes() for f in result.figures}
    assert {base64.b64decode(e) for e in embedded} == files
    readme = (out / "README.md").read_text()
    for link in re.findall(r"\]\(([^)]+)\)", readme):
        assert (out / link).is_file(), link
    assert "<table" in html and "m3l - e2e" in html


def test_figure_csvs_are_the_tables_they_draw(report):
    out, result = report
    a = result.analysis
    curve = pd.read_csv(out / "figures" / "curves_simnoise_insertion.csv")
    assert np.allclose(curve["estimate"], a.points["estimate"]) and list(curve["cell"]) == list(a.points["cell"])
    cells = pd.read_csv(out / "tables" / "cells.csv")
    assert np.allclose(cells["wilson_low"], a.cells["wilson_low"])
    gen = pd.read_csv(out / "figures" / "generalization_simnoise_insertion.csv")
    assert set(gen["condition"]) == {"clean", "pegs=heldout"}
    examples = pd.read_csv(out / "figures" / "examples_simnoise_insertion.csv")
    assert list(examples["cell"]) == ["{}", *[c for c in NOISE_CELLS if c != "{}"]]
    # Noise raises the image's spread; the scene factor changes the peg, not the noise.
    std = examples.set_index("cell")["image_std"]
    assert std['{"vision":0.1}'] < std['{"vision":0.2}'] < std['{"vision":0.4}']


def test_every_figure_csv_names_its_one_interval_kind_and_its_caption_says_it(report):
    out, result = report
    captions = {f.name: f.caption for f in result.figures}
    words = {"seed": "seed-level interval", "pooled": "Wilson interval on each cell's episodes pooled"}
    for f in result.figures:
        kinds = set(pd.read_csv(out / "figures" / f"{f.name}.csv")["interval_kind"])
        assert len(kinds) == 1, (f.name, kinds)
        kind = kinds.pop()
        if f.name.startswith(("curves_", "generalization_")):
            assert kind == "seed" and words[kind] in captions[f.name], f.name  # 2 seeds each
    curves = pd.read_csv(out / "tables" / "curves.csv")
    assert set(curves["interval_kind"]) == {"seed"}
    readme = (out / "README.md").read_text()
    assert "| interval |" in readme and "seed mean, Student t over training seeds" in readme  # the curves table


def _write_outcomes(path, outcomes: dict):
    """Episodes with given outcomes: outcomes[cell] = 0/1 array over episode seeds (one policy)."""
    with ResultsStore(path) as store:
        run = store.start_run("simnoise", "d", NOISE_TOML.format(episodes=40), {})
        store.add_policy("p", "sim", "insertion", "m3l", 0, 0, {})
        rows = []
        for cell, values in outcomes.items():
            factor, level = NOISE_CELLS[cell]
            for i, v in enumerate(values):
                rows.append({"run_id": run, "policy_digest": "p", "task": "insertion", "method": "m3l",
                             "training_seed": 0, "protocol": "simnoise", "cell": cell, "factor": factor, "level": level,
                             "episode_seed": i, "deterministic": True, "success": bool(v), "episode_return": 0.0,
                             "length": 1, "realized": {}})
        store.add_episodes(rows)


def test_latex_marks_significance_only_after_correction(tmp_path):
    n = 40
    clean = np.ones(n, int)
    big = clean.copy()
    big[:20] = 0  # 20 broken pairs: significant after any correction
    small = clean.copy()
    small[:6] = 0  # 6 broken pairs: raw two-sided McNemar p = 2 / 2^6 = 0.031
    outcomes = {"{}": clean, '{"vision":0.1}': clean, '{"vision":0.2}': small, '{"vision":0.4}': big}
    _write_outcomes(tmp_path / "s.sqlite", outcomes)
    with ResultsStore(tmp_path / "s.sqlite") as store:
        episodes, runs, policies = read_store_frames(store)
    result = write_report(tmp_path / "out", episodes, runs, policies, examples=False, log=lambda _: None)
    paired = result.analysis.paired.set_index("cell")
    raw = paired.loc['{"vision":0.2}', "mcnemar_p"]
    assert raw == pytest.approx(2 * 0.5 ** 6) and raw < 0.05
    # Three perturbed cells: Holm multiplies the second smallest by 2, BH by 3/2.
    holm, bh = paired.loc['{"vision":0.2}', "mcnemar_p_holm"], paired.loc['{"vision":0.2}', "mcnemar_p_bh"]
    assert holm == pytest.approx(2 * raw) and holm > 0.05
    assert bh == pytest.approx(1.5 * raw) and bh < 0.05
    tex = (tmp_path / "out" / "tables" / "paired_simnoise_insertion.tex").read_text()
    rows = {line.split(" & ")[1]: line for line in tex.splitlines() if line.startswith("m3l & ")}
    assert rows["vision=0.4"].count(r"\textsuperscript{*}") == 1  # Holm-significant
    assert r"\textsuperscript{*}" not in rows["vision=0.2"]  # raw p < 0.05 alone earns no Holm mark
    assert r"\textsuperscript{\dag}" in rows["vision=0.2"]  # ... only the BH (false discovery) mark
    assert r"\textsuperscript" not in rows["vision=0.1"]
    assert r"\begin{tabular}" in tex and r"\bottomrule" in tex and "Holm-adjusted" in tex
    md = (tmp_path / "out" / "README.md").read_text()
    assert "| 50.0%* |" in md and "| 15.0%† |" in md


def test_learning_curves_and_mae_reconstructions_from_the_stores_checkpoints(tmp_path, monkeypatch):
    from m3l_eval.models import ModelSpec, get_method
    from m3l_eval.train.checkpoint import save_checkpoint

    tiny = dict(action_dim=3, n_tactile=2, frame_stack=2, dim=32, depth=1, heads=2, mlp_dim=64, decoder_dim=32,
                decoder_depth=1, decoder_heads=2, decoder_mlp_dim=64, stem_widths=(8, 16, 16), mask_ratio=0.95,
                tactile_weight=10.0, state_size=23, grid=4)
    spec = ModelSpec(method="m3l", **tiny)
    ckpt = tmp_path / "policies" / "insertion-m3l-s0.safetensors"
    save_checkpoint(ckpt, get_method("m3l").build(spec), task="insertion", method="m3l", training_seed=0, env_steps=10,
                    train_config={}, model_spec=spec, obs_spec={"keys": ["image", "tactile"], "frame_stack": 2})
    curve = pd.DataFrame({"env_steps": [0, 50, 100], "eval_success_rate": [0.0, 0.4, 0.7],
                          "eval_ci_low": [0.0, 0.2, 0.5], "eval_ci_high": [0.2, 0.6, 0.85]})
    curve.to_csv(tmp_path / "policies" / "insertion-m3l-s0.curve.csv", index=False)
    fill_store(tmp_path / "s.sqlite", {"m3l": RATES["m3l"], "e2e": RATES["e2e"]}, episodes=10,
               sources={("m3l", 0): "policies/insertion-m3l-s0.safetensors",
                        ("e2e", 0): "policies/insertion-e2e-s0.safetensors"})
    with ResultsStore(tmp_path / "s.sqlite") as store:
        episodes, runs, policies = read_store_frames(store)
    monkeypatch.chdir(tmp_path)  # files under the working directory are named relative to it
    result = write_report(tmp_path / "out", episodes, runs, policies, examples=False, curve_dirs=(tmp_path,),
                          log=lambda _: None)
    names = {f.name for f in result.figures}
    assert {"learning_curves_insertion", "reconstruction_insertion_m3l_s0"} <= names
    drawn = pd.read_csv(tmp_path / "out" / "figures" / "learning_curves_insertion.csv")
    assert list(drawn["eval_success_rate"]) == [0.0, 0.4, 0.7] and set(drawn["method"]) == {"m3l"}
    rec = pd.read_csv(tmp_path / "out" / "figures" / "reconstruction_insertion_m3l_s0.csv")
    assert list(rec["modality"]) == ["image", "tactile0", "tactile1"]
    # A committed figure's data names its files relative to the project, not by this machine's paths.
    assert set(rec["checkpoint"]) == {"policies/insertion-m3l-s0.safetensors"}
    assert set(drawn["curve_csv"]) == {"policies/insertion-m3l-s0.curve.csv"}
    # 95 % of 3 x 16 tokens masked: int(0.95 * 48) = 45, the image keeps 16 - 15 = 1 of its 16.
    assert rec["visible_token_fraction"].iloc[0] == pytest.approx(1 / 16)
    # The e2e checkpoint named in the store is not there: no curve is drawn for it, and the report says so.
    assert any("insertion-e2e-s0.safetensors" in s and "learning curve" in s for s in result.skipped)
    assert "insertion-e2e-s0" in (tmp_path / "out" / "README.md").read_text()


def test_a_curve_already_below_the_threshold_when_clean_does_not_break_at_its_first_level():
    from m3l_eval.report.analysis import CURVE_SUMMARY_COLUMNS
    from m3l_eval.report.build import curves_display

    rows = pd.DataFrame([{c: None for c in CURVE_SUMMARY_COLUMNS} for _ in range(3)])
    rows = rows.assign(method="m3l", deterministic=True, axis="vision", side="", unit="sigma", rates="",
                       normalized_auc=0.5, auc_relative_to_clean=1.0, break_threshold=0.5, clean_rate=[0.95, 0.3, 0.9],
                       clean_low=[0.8, 0.2, 0.7], clean_high=[0.99, 0.42, 0.97],
                       breaking_severity=[0.2, 0.0, np.nan], worst_x=0.5, worst_rate=0.1, worst_low=0.0, worst_high=0.3)
    assert list(curves_display(rows)["breaks at"]) == ["0.2 (<0.5)", "below at clean (<0.5)", "- (<0.5)"]
