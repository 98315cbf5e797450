"""Model cards for shipped policies: what was trained, how long, and how well it really does.

`write_model_card(checkpoint)` evaluates the policy in-domain on `episodes` fixed seeds (paired
with the same seeds for a random policy), and writes `<stem>.md` beside the checkpoint with the
success rate and its 95 % Wilson interval, whether it clearly beats random (its lower bound above
the random policy's upper bound), the learning curve (a PNG drawn from `<stem>.curve.csv`), and
the training metadata. `update_policy_index(folder)` rewrites the folder's README table, if it
wrote that README (a hand-written one is left alone).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from m3l_eval.evaluate.protocol import parse_protocol
from m3l_eval.train.checkpoint import file_digest, read_metadata
from m3l_eval.train.run_files import STATE, SUFFIX, paths_for

CARD_FIRST_SEED = 2_000_000  # in-domain test seeds: used by neither training resets nor its evaluations
AIM = {"insertion": 0.7, "insertion_v1": 0.7}  # issue #20's aim, by the paper's measure: sampled actions


def _insertion_blind_floor(task: str, episodes: int, std) -> tuple[int, int]:
    """Successes of a policy that does not look (pressed down over the middle of the hole's range) on
    the card's seeds: with its mean action, and sampling with `std` per action dimension. On insertion
    the action noise alone finds the hole often (docs/design-notes.md, "Session 13"), so a sampled
    success rate is read against this, not against random."""
    from m3l_eval.envs.insertion_oracles import run_oracle

    blind = "blind Gaussian policy"
    return (sum(run_oracle(blind, task, episodes, CARD_FIRST_SEED, std=0.0)),
            sum(run_oracle(blind, task, episodes, CARD_FIRST_SEED, std=std)))


# Tasks where a policy blind to its observation succeeds often: task -> its floor on the card's seeds.
BLIND_FLOORS = {"insertion": _insertion_blind_floor, "insertion_v1": _insertion_blind_floor}


@dataclass(frozen=True)
class CardResult:
    success: int
    episodes: int
    low: float
    high: float
    random_high: float
    mean_return: float

    @property
    def rate(self) -> float:
        return self.success / self.episodes

    @property
    def beats_random(self) -> bool:
        return self.low > self.random_high


def card_path_for(checkpoint: Path) -> Path:
    """The model card beside a checkpoint: `<name without .safetensors>.md` (a best file gets its own)."""
    return checkpoint.with_name(checkpoint.name.removesuffix(SUFFIX) + ".md")


def evaluate_in_domain(checkpoint, episodes: int = 100, batch: int = 25, deterministic: bool = True,
                       random_high: float | None = None) -> CardResult:
    """In-domain success on the card's seeds; the random policy runs on the same seeds unless its
    upper bound is given (a second pass of the same policy, sampling). The episodes take the path of
    every sweep (protocol -> cells -> episodes -> a results store, here a temporary one) and the
    numbers are read from the per-cell summary every report reads."""
    import tempfile

    from m3l_eval.evaluate import PolicyLoadError, ProtocolError
    from m3l_eval.evaluate.sweep import run_sweep
    from m3l_eval.report.analysis import cell_table
    from m3l_eval.store import ResultsStore
    from m3l_eval.train.checkpoint import CheckpointError

    meta = read_metadata(checkpoint)  # CheckpointError for a file that is not an intact checkpoint
    protocol = parse_protocol({"name": "model-card", "task": meta["task"], "episodes": episodes,
                               "first_seed": CARD_FIRST_SEED})
    refs = [str(checkpoint)] + (["random"] if random_high is None else [])
    with tempfile.TemporaryDirectory(prefix="m3l-card-") as tmp, ResultsStore(Path(tmp) / "card.sqlite") as store:
        try:
            plan = run_sweep(protocol, refs, store, deterministic=deterministic, batch_size=batch,
                             log=lambda line: None).plan
        except (PolicyLoadError, ProtocolError) as err:  # the checkpoint's weights do not load or fit its task
            raise CheckpointError(str(err)) from None
        episodes_frame = store.episodes(protocol.name)
    digest = plan.policies[0].digest
    cells = cell_table(episodes_frame, by_policy=True).set_index("policy_digest")
    mine = cells.loc[digest]
    if random_high is None:
        random_high = float(cells.loc[plan.policies[1].digest, "wilson_high"])
    return CardResult(int(mine["successes"]), int(mine["episodes"]), float(mine["wilson_low"]),
                      float(mine["wilson_high"]), random_high, float(mine["mean_return"]))


def _plot_curve(curve: Path, out: Path, title: str, selected_step: int | None = None) -> bool:
    if not curve.is_file():
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        with open(curve, encoding="utf-8") as handle:
            every = list(csv.DictReader(handle))
        rows = [r for r in every if r["eval_success_rate"] != ""]
        # Training episodes sample their actions: the measure of the paper's own curves (rollout/avg_success).
        trained = [r for r in every if r.get("train_success_rate", "") != ""]
        steps = np.array([float(r["env_steps"]) for r in rows])
        rate = np.array([float(r["eval_success_rate"]) for r in rows])
        low = np.array([float(r["eval_ci_low"]) for r in rows])
        high = np.array([float(r["eval_ci_high"]) for r in rows])
        trained_xy = ([float(r["env_steps"]) for r in trained], [float(r["train_success_rate"]) for r in trained])
    except (OSError, UnicodeDecodeError, csv.Error, KeyError, TypeError, ValueError):
        return False  # a damaged curve: the card goes without its figure
    if not rows and not trained:
        return False
    fig, ax = plt.subplots(figsize=(5, 3.2))
    if rows:
        ax.fill_between(steps, low, high, alpha=0.25, label="95 % Wilson interval")
        ax.plot(steps, rate, marker="o", ms=3, label=f"evaluation, mean action ({rows[-1]['eval_episodes']} episodes)")
    if trained:
        ax.plot(*trained_xy, color="C1", lw=1, alpha=0.8, label="training episodes, sampled (last 100)")
    if selected_step is not None:  # a best-evaluated checkpoint: its run may have gone on past it
        ax.axvline(selected_step, color="0.4", ls="--", lw=1, label="this checkpoint (best evaluation)")
    ax.set(xlabel="environment steps", ylabel="success rate", ylim=(-0.02, 1.02), title=title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return True


def _evaluation_gaps(curve: Path) -> list[int]:
    """Env steps between consecutive evaluations in a curve (empty for fewer than two, or a damaged file)."""
    try:
        with open(curve, encoding="utf-8") as handle:
            steps = [int(float(r["env_steps"])) for r in csv.DictReader(handle) if r.get("eval_success_rate", "") != ""]
    except (OSError, UnicodeDecodeError, csv.Error, KeyError, TypeError, ValueError):
        return []
    return [b - a for a, b in zip(steps, steps[1:])]


def curve_data_line(curve: Path, cfg: dict) -> str:
    """The card's line on its curve file. Training evaluates at the end of the first update that ends
    eval_every steps or more after the evaluation before it (train/ppo.py), so with long updates the gap
    is eval_every rounded up to whole updates (65,536 for 50,000 with 32,768-step updates), and shorter
    at a run's end or a resume: the line gives the gaps the curve has, not eval_every alone."""
    gaps = _evaluation_gaps(curve)
    when = (f"one at the end of each update that ends {cfg.get('eval_every', 0):,} steps or more after the "
            f"evaluation before it, and one at the run's last step")
    if gaps:
        values, counts = np.unique(gaps, return_counts=True)
        commonest = int(values[counts.argmax()])
        when += (f": every {commonest:,} steps here" if len(values) == 1 else
                 f": mostly every {commonest:,} steps here ({counts.max()} of {len(gaps)} gaps; "
                 f"{int(values[0]):,}-{int(values[-1]):,} in all)")
    return (f"Data: `{curve.name}` (evaluations of {cfg.get('eval_episodes', '?')} fixed seeds, mean action, {when}; "
            f"and the success of the last 100 training episodes, sampled, after every update).")


def _train_command(meta: dict) -> str:
    """The command that retrains this policy today: its preset, plus `--set` for every value the
    preset has changed since (or that was never the preset's), and the steps it really ran."""
    from m3l_eval.train.presets import PRESETS, TrainConfig, preset

    cfg = meta["train_config"]
    name = cfg.get("preset") if cfg.get("preset") in PRESETS else "cpu"
    base = preset(name, meta["task"], meta["method"]).to_dict()
    saved = TrainConfig.from_dict(cfg).to_dict()
    sets = []
    for key, value in saved.items():
        if key != "total_steps" and value != base[key]:
            text = ",".join(map(str, value)) if isinstance(value, (tuple, list)) else str(value)
            sets.append(f" --set {key}={text}")
    return (f"m3l-eval train --task {meta['task']} --method {meta['method']} --seed {meta['training_seed']} "
            f"--preset {name} --steps {meta['env_steps']}{''.join(sets)}")


def _config_summary(cfg: dict) -> str:
    """The values that decide a run, as trained (a preset can change after a policy ships)."""
    keys = ["n_envs", "rollout", "batch_size", "epochs", "lr", "frame_stack", "dim", "depth", "grid",
            "mae_batch_size", "mask_ratio", "log_std_init", "readout", "feature_norm", "stem_norm"]
    return ", ".join(f"{k} {cfg[k]}" for k in keys if k in cfg)


def _blind_floor(checkpoint, task: str, result: CardResult, sampled: CardResult) -> tuple[list[str], list[str]]:
    """The card's rows and verdict lines for a task with a blind floor (none for other tasks): a
    policy that ignores its observation, with the mean action and sampling with this policy's own std."""
    if task not in BLIND_FLOORS:
        return [], []
    from m3l_eval.stats import wilson_interval
    from m3l_eval.train.checkpoint import load_agent

    std = load_agent(checkpoint)[0].actor_logstd.detach().exp().numpy().astype(float)
    mean_wins, sampled_wins = BLIND_FLOORS[task](task, result.episodes, std)
    n = result.episodes
    rows, verdict = [], []
    for what, wins, mine in (("mean action", mean_wins, result), ("sampled with this policy's std "
                             f"({', '.join(f'{s:.2f}' for s in std)})", sampled_wins, sampled)):
        ci = wilson_interval(wins, n, level=0.95)
        rows.append(f"| blind policy, same seeds, {what} | {wins / n:.1%} ({wins}/{n}; 95 % Wilson "
                    f"[{ci.low:.1%}, {ci.high:.1%}]) |")
        if mine.low <= ci.high:
            verdict.append(f"**Not clearly above the blind floor** with the {what.split(' (')[0]}: its lower bound "
                           f"({mine.low:.1%}) does not clear the upper bound of a policy that does not look "
                           f"({ci.high:.1%}).")
    return rows, verdict


def write_model_card(checkpoint, episodes: int = 100, command: str | None = None) -> Path:
    checkpoint = Path(checkpoint)
    meta = read_metadata(checkpoint)
    result = evaluate_in_domain(checkpoint, episodes)
    # Sampled actions too: the reference's own evaluation callback sampled (deterministic=False).
    sampled = evaluate_in_domain(checkpoint, episodes, deterministic=False, random_high=result.random_high)
    paths = paths_for(checkpoint)
    card = card_path_for(checkpoint)
    stem = card.stem
    curve_png = checkpoint.with_name(stem + ".curve.png")
    selection = meta.get("selection")
    has_curve = _plot_curve(paths["curve"], curve_png, f"{meta['task']} {meta['method']} seed {meta['training_seed']}",
                            selection["env_steps"] if selection else None)
    cfg = meta["train_config"]
    aim = AIM.get(meta["task"])
    floor_rows, floor_verdict = _blind_floor(checkpoint, meta["task"], result, sampled)
    verdict = []
    if not result.beats_random:
        verdict.append(f"**Falls short:** its 95 % lower bound ({result.low:.1%}) does not clear the random "
                       f"policy's upper bound ({result.random_high:.1%}); it does not clearly beat random.")
    if aim is not None and sampled.rate < aim:
        verdict.append(f"**Falls short of the {aim:.0%} aim** for {meta['task']} in-domain success with sampled "
                       f"actions (the paper's measure): {sampled.rate:.1%}.")
    if not verdict:
        verdict.append("Clearly beats a random policy (lower bound above the random policy's upper bound).")
    if sampled.beats_random != result.beats_random:
        verdict.append(f"With sampled actions it {'does' if sampled.beats_random else 'does not'} clearly beat "
                       f"random ({sampled.rate:.1%}, lower bound {sampled.low:.1%}); the verdict above is for the "
                       f"deterministic policy, which the evaluation commands run by default.")
    verdict += floor_verdict
    command = command or _train_command(meta)
    picked = []
    if selection is not None:
        k = round(selection["eval_success_rate"] * selection["eval_episodes"])
        picked = [f"| selected | the run's best evaluation, {k}/{selection['eval_episodes']} (mean return "
                  f"{selection['eval_mean_return']:.1f}) at step {selection['env_steps']:,}, on evaluation seeds "
                  f"from {selection['first_seed']:,}; the success above is on other seeds, so it carries no "
                  f"selection bias |"]
    lines = [
        f"# {stem}", "",
        "| | |", "|---|---|",
        f"| task | `{meta['task']}` |", f"| method | `{meta['method']}` |",
        f"| training seed | {meta['training_seed']} |", f"| env steps | {meta['env_steps']:,} |",
        f"| wall time | {meta['wall_time_s'] / 60:.0f} min (CPU, {cfg.get('n_envs', '?')} env workers) |",
        f"| preset | `{cfg.get('preset', 'custom')}` |", *picked,
        f"| hyper-parameters | {_config_summary(cfg)} |",
        f"| in-domain success | **{result.rate:.1%}** ({result.success}/{result.episodes}; 95 % Wilson "
        f"[{result.low:.1%}, {result.high:.1%}]) |",
        f"| in-domain success, sampled actions | {sampled.rate:.1%} ({sampled.success}/{sampled.episodes}; "
        f"95 % Wilson [{sampled.low:.1%}, {sampled.high:.1%}]) |",
        f"| random policy, same seeds | upper 95 % bound {result.random_high:.1%} |", *floor_rows,
        f"| mean return | {result.mean_return:.1f} |",
        f"| file sha256 | `{file_digest(checkpoint)}` |", "",
        *verdict, "",
        f"Evaluated with the mean action (and again with sampled actions) on episode seeds {CARD_FIRST_SEED}-{CARD_FIRST_SEED + result.episodes - 1} "
        f"(the task's training conditions), which neither training resets nor its periodic evaluations use.",
        "", f"Trained with: `{command}`", "",
    ]
    if has_curve:
        lines += ["## Learning curve", "", f"![learning curve]({curve_png.name})", "",
                  curve_data_line(paths["curve"], cfg), ""]
    card.write_text("\n".join(lines))
    return card


INDEX_MARKER = "<!-- generated by m3l-eval card: rewritten from this folder's checkpoints and model cards -->"
INDEX_TITLE = "# Shipped policies"
INDEX_HEADER = ("| policy | task | method | seed | env steps | wall time | kept | in-domain success (95 % Wilson) "
                "| sampled (95 % Wilson) |")


def is_generated_index(path: Path) -> bool:
    """Whether `path` is an index `update_policy_index` wrote (or may write: it does not exist yet).
    Its first line is the marker; an index written before the marker existed is known by its title
    and table header."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return True
    except (OSError, UnicodeDecodeError):
        return False
    lines = text.splitlines()
    if lines and lines[0].strip() == INDEX_MARKER:
        return True
    return bool(lines) and lines[0].strip() == INDEX_TITLE and INDEX_HEADER in lines


def update_policy_index(folder, log=None) -> Path | None:
    """Rewrite the folder's README.md, the table of its checkpoints and their model cards, but only
    if that file is missing or was generated: a hand-written README.md (training/'s, say) is left as
    it is, and None returned. A file in the folder that is not an intact checkpoint is left out of
    the table; `log` hears one line for each such file and for a README.md left alone."""
    from m3l_eval.train.checkpoint import CheckpointError

    log = log or (lambda line: None)
    folder = Path(folder)
    index = folder / "README.md"
    if not is_generated_index(index):
        log(f"index: left {index} as it is (m3l-eval card did not write it); the card is written all the same")
        return None
    rows = []
    for checkpoint in sorted(folder.glob("*.safetensors")):
        if checkpoint.name.endswith(STATE):
            continue
        try:
            meta = read_metadata(checkpoint)
        except CheckpointError as err:
            log(f"index: skipped {checkpoint.name} ({str(err).removeprefix(str(checkpoint) + ': ')})")
            continue
        card = card_path_for(checkpoint)
        summary = sampled = ""
        if card.is_file():
            try:
                card_lines = card.read_text(encoding="utf-8").splitlines()
            except (OSError, UnicodeDecodeError):
                card_lines = []
            for line in card_lines:
                try:
                    if line.startswith("| in-domain success |"):
                        summary = line.split("|")[2].strip()
                    elif line.startswith("| in-domain success, sampled actions |"):
                        cell = line.split("|")[2].strip()  # "13.0% (13/100; 95 % Wilson [7.8%, 21.0%])"
                        sampled = f"{cell.split(';')[0]}) {cell[cell.index('['): cell.index(']') + 1]}"
                except (IndexError, ValueError):
                    pass  # a hand-edited card: its cell stays empty
        kept = "best evaluation" if "selection" in meta else "last"
        rows.append(f"| [{checkpoint.name}]({card.name}) | {meta['task']} | {meta['method']} | {meta['training_seed']} "
                    f"| {meta['env_steps']:,} | {meta['wall_time_s'] / 60:.0f} min | {kept} | {summary} | {sampled} |")
    text = "\n".join([
        INDEX_MARKER,
        INDEX_TITLE, "",
        "Trained by `m3l-eval train` with the `cpu` preset on this project's 2-core machines; each has a model",
        "card (`.md`) with its in-domain success over 100 episodes and its learning curve. Load with",
        "`m3l-eval noise --policy policies/FILE` or `m3l_eval.evaluate.load_policy`. Wall times are as measured",
        "on 2 cores, often shared by two or three training runs at once. \"Kept\": the run's last checkpoint,",
        "or its best-evaluated one (picked on the training evaluations' seeds, never on the card's).",
        "In-domain success is of the mean action (what the evaluation commands run by default); \"sampled\"",
        "is the same policy sampling its actions (`--stochastic`), the measure of the paper's own curves.", "",
        INDEX_HEADER,
        "|---|---|---|---|---|---|---|---|---|", *rows, ""])
    try:
        index.write_text(text)
    except OSError as err:
        log(f"index: cannot write {index} ({err.strerror or err}); the card is written all the same")
        return None
    return index
