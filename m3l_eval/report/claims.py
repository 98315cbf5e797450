"""The paper's claims, each tested on a store's episodes and the runs' learning curves.

What each test is was fixed before the data it reads were seen (docs/design-notes.md, "Session 15"):

* (a) M3L degrades less than end-to-end under Gaussian noise. A policy's *degradation* on a noise
  axis is the mean, over the axis's noisy cells, of its paired drop (clean rate minus noisy rate on
  the same episode seeds). The effect is e2e's mean degradation minus m3l's over training seeds
  (positive: the claim's direction), Welch's test and interval, Holm over the axes of one task.
* (d) The M3L vision policy (m3l-vision) generalizes better than vision-mae to camera poses not seen in
  training (Fig. 15, the egg), fixed in docs/design-notes.md, "Session 16": a policy's drop is the mean,
  over the held-out poses, of its paired drop from the training view, and the effect is vision-mae's
  mean drop minus m3l-vision's, tested as (a) (one test, so Holm leaves its p alone).
* (e) M3L learns faster than qi2023 and vision-mae, and touch-mae is worse (Fig. 11). A run's
  learning speed is the area under its training episodes' success curve (sampled actions) over
  [first logged step, B], normalised by the span, B the smallest last step among the runs compared.
  The effect is m3l's mean area minus the baseline's, Welch's test and interval with the exact
  Mann-Whitney test beside it, Holm over the baselines.

A claim *holds* where the Holm-adjusted p is at most alpha and the effect has the claim's sign, is
*opposite* where it is significant with the other sign, and *not shown* otherwise; with fewer than 2
seeds in a method it is *not tested*, and an interval about the particular policies (a bootstrap over
episode seeds) is given in its place.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
import pandas as pd

from m3l_eval.report.analysis import CLEAN, MODE, checkpoints
from m3l_eval.report.render import fmt_p
from m3l_eval.stats import holm_adjust, mann_whitney_u_test, welch_difference_interval, welch_t_test

HOLDS, OPPOSITE, NOT_SHOWN, NOT_TESTED = "holds", "opposite", "not shown", "not tested"
POINTS, RETURN = "points", "episode return"  # a drop in success (percentage points), or in episode return
_OUTCOME = {POINTS: "success", RETURN: "episode_return"}  # the episodes' column each unit reads
AT_THE_FLOOR = "not testable on success"
NOISE_BASELINE = "e2e"
LEARNING_BASELINES = ("qi2023", "vision-mae", "touch-mae")
# A run whose curve stops before this fraction of the longest compared run's is still training.
FINISHED_FRACTION = 0.9
BOOTSTRAP_RESAMPLES = 4000
BOOTSTRAP_SEED = 20261218  # fixed, so a redraw gives the same interval


@dataclass(frozen=True)
class ClaimTest:
    """One tested comparison of one claim (a claim on several axes or baselines has several)."""

    claim: str  # "a", "d" or "e"
    task: str
    subject: str  # the noise axis or the baseline
    baseline: str  # the method m3l is compared with
    statement: str
    verdict: str
    effect: float  # in the claim's direction: positive supports it
    low: float
    high: float
    interval: str
    test: str
    p: float
    p_holm: float
    seeds_m3l: int
    seeds_other: int
    values_m3l: str  # the per-seed values in percentage points (degradation or area), for the reader to check
    values_other: str
    note: str = ""
    method: str = "m3l"  # the M3L side of the comparison (m3l-vision in claim (d))
    unit: str = POINTS  # what effect, interval and per-seed values are in: success points, or episode return


COLUMNS = list(ClaimTest.__dataclass_fields__)


def _verdict(effect: float, p_holm: float, alpha: float) -> str:
    if not np.isfinite(p_holm):
        return NOT_SHOWN
    if p_holm <= alpha:
        return HOLDS if effect > 0 else OPPOSITE
    return NOT_SHOWN


def _values(values, seeds, unit: str = POINTS) -> str:
    """Each training seed's value, labelled with the seed: "s8 +2.8, s9 +0.8"."""
    return ", ".join(f"s{seed} {_amount(v, unit)}" for v, seed in zip(values, seeds))


def _training_seeds(episodes: pd.DataFrame, digests) -> list:
    seed_of = episodes.drop_duplicates("policy_digest").set_index("policy_digest")["training_seed"]
    return [int(seed_of[d]) if d in seed_of.index and pd.notna(seed_of[d]) else "?" for d in digests]


def _with_holm(tests: list[dict], alpha: float) -> list[ClaimTest]:
    """Holm over the tests of one family that have a p-value, then each one's verdict."""
    ps = np.array([t["p"] for t in tests], dtype=float)
    ok = np.isfinite(ps)
    adjusted = np.full(ps.shape, np.nan)
    if ok.any():
        adjusted[ok] = holm_adjust(ps[ok])
    out = []
    for t, p_holm in zip(tests, adjusted):
        verdict = t.pop("verdict", None) or _verdict(t["effect"], p_holm, alpha)
        out.append(ClaimTest(**t, p_holm=float(p_holm), verdict=verdict))
    return out


# ---- (a) noise ------------------------------------------------------------------------------------------

def degradation_per_policy(episodes: pd.DataFrame, noisy_cells: list[str], outcome: str = "success") -> pd.Series:
    """policy_digest -> mean over ``noisy_cells`` of (clean mean - noisy mean) of ``outcome`` (success:
    the rate; or episode_return) on shared episode seeds, in training-seed order (as the claims print them)."""
    out = {}
    for _, digest, group in checkpoints(episodes):
        clean = group[group["cell"] == CLEAN].set_index("episode_seed")[outcome].astype(float)
        drops = []
        for cell in noisy_cells:
            noisy = group[group["cell"] == cell].set_index("episode_seed")[outcome].astype(float)
            shared = clean.index.intersection(noisy.index)
            if len(shared):
                drops.append(clean[shared].mean() - noisy[shared].mean())
        if drops and len(drops) == len(noisy_cells):
            out[digest] = float(np.mean(drops))
    return pd.Series(out, dtype=float)


def _outcome_matrix(group: pd.DataFrame, cells: list[str], outcome: str = "success") -> np.ndarray:
    """(cells, episode seeds shared by all of them) outcomes of one policy; the clean cell first."""
    table = group[group["cell"].isin(cells)].pivot_table(index="cell", columns="episode_seed", values=outcome,
                                                         aggfunc="first")
    return table.reindex(cells).dropna(axis=1).to_numpy(float)


def pooled_degradation_interval(episodes_m3l: pd.DataFrame, episodes_other: pd.DataFrame, noisy_cells: list[str],
                                level: float, outcome: str = "success") -> tuple[float, float, float]:
    """The effect over these policies' episodes, with a percentile bootstrap over episode seeds (each
    policy's seeds resampled once for all its cells, so clean and noisy twins stay paired)."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    cells = [CLEAN, *noisy_cells]

    def method_draws(episodes):
        draws, point = [], []
        for _, group in episodes.groupby("policy_digest", sort=True):
            m = _outcome_matrix(group, cells, outcome)
            if m.shape[1] == 0:
                continue
            rates = m.mean(axis=1)
            point.append(float(np.mean(rates[0] - rates[1:])))
            idx = rng.integers(0, m.shape[1], size=(BOOTSTRAP_RESAMPLES, m.shape[1]))
            resampled = m[:, idx].mean(axis=2)  # (cells, resamples)
            draws.append((resampled[0] - resampled[1:]).mean(axis=0))
        return np.mean(point), np.mean(draws, axis=0)

    point_m3l, draws_m3l = method_draws(episodes_m3l)
    point_other, draws_other = method_draws(episodes_other)
    effect = draws_other - draws_m3l
    low, high = np.quantile(effect, [(1 - level) / 2, (1 + level) / 2])
    return float(point_other - point_m3l), float(low), float(high)


def noise_claims(episodes: pd.DataFrame, points: pd.DataFrame, panels, *, level: float = 0.95,
                 alpha: float = 0.05) -> list[ClaimTest]:
    """Claim (a) on every (protocol, task) of ``panels`` (Fig. 12's noise panels), per axis and mode."""
    out = []
    for protocol, task, _ in panels:
        here = points[(points["protocol"] == protocol) & (points["task"] == task)]
        for mode, rows in here.groupby(MODE, sort=False):
            mine = episodes[(episodes["protocol"] == protocol) & (episodes["task"] == task) & (episodes[MODE] == mode)]
            by = {m: mine[mine["method"] == m] for m in ("m3l", NOISE_BASELINE)}
            family = []
            for axis, curve in rows.groupby("axis", sort=False):
                if not {"m3l", NOISE_BASELINE} <= set(curve["method"]):
                    continue
                cells = sorted(set(curve.loc[~curve["is_clean"], "cell"]))
                d = {m: degradation_per_policy(by[m], cells) for m in by}
                family.append(_noise_test(task, axis, mode, cells, by, d, level))
            out += _with_holm(family, alpha)
    return out


def _noise_test(task, axis, mode, cells, by, d, level) -> dict:
    return _drop_test("a", task, f"{axis}, {_mode_words(mode)}",
                      f"M3L degrades less than {NOISE_BASELINE} under Gaussian noise ({axis}, {len(cells)} levels)",
                      "m3l", NOISE_BASELINE, cells, by, d, level)


def _mode_words(mode) -> str:
    return "mean action" if bool(mode) else "sampled actions"


def _drop_test(claim, task, subject, statement, method, baseline, cells, by, d, level, unit: str = POINTS) -> dict:
    """``method`` against ``baseline`` on their mean paired drops ``d`` (in ``unit``) over ``cells``: Welch
    over training seeds with two or more a method, else a bootstrap over these policies' episode seeds, not tested."""
    mine, other = d[method].to_numpy(), d[baseline].to_numpy()
    base = dict(claim=claim, task=task, baseline=baseline, subject=subject, statement=statement, method=method,
                seeds_m3l=len(mine), seeds_other=len(other), unit=unit,
                values_m3l=_values(mine, _training_seeds(by[method], d[method].index), unit),
                values_other=_values(other, _training_seeds(by[baseline], d[baseline].index), unit))
    if len(mine) >= 2 and len(other) >= 2:
        iv = welch_difference_interval(other, mine, level)
        test = welch_t_test(other, mine)
        return {**base, "effect": iv.estimate, "low": iv.low, "high": iv.high,
                "interval": f"{level:.0%} Welch t interval over training seeds",
                "test": "Welch t-test over training seeds (two-sided)", "p": test.pvalue}
    effect, low, high = pooled_degradation_interval(by[method], by[baseline], cells, level, _OUTCOME[unit])
    return {**base, "effect": effect, "low": low, "high": high, "verdict": NOT_TESTED,
            "interval": f"{level:.0%} bootstrap over episode seeds (these policies, not the method)",
            "test": "no test: a method-level test needs at least 2 training seeds a method", "p": float("nan"),
            "note": "about these trained policies only"}


# ---- (d) camera pose ------------------------------------------------------------------------------------

CAMERA_METHOD, CAMERA_BASELINE = "m3l-vision", "vision-mae"
# Below this success in the training view a drop in success can hardly show (a policy at 0 % cannot lose):
# a claim (d) that does not hold there is "not testable on success", not "not shown"; one whose test
# shows a difference keeps its verdict (docs/design-notes.md, "Session 21").
CAMERA_FLOOR = 0.2  # 10 of the sweep's 50 training-view episodes


def camera_claims(episodes: pd.DataFrame, panels, *, level: float = 0.95, alpha: float = 0.05) -> list[ClaimTest]:
    """Claim (d) on every (protocol, task, held-out camera cells) of ``panels``, per action mode with
    episodes of both methods; each policy's drop is read only where it ran every held-out cell."""
    out = []
    for protocol, task, cells in panels:
        here = episodes[(episodes["protocol"] == protocol) & (episodes["task"] == task)]
        for mode, rows in here.groupby(MODE, sort=False):
            by = {m: rows[rows["method"] == m] for m in (CAMERA_METHOD, CAMERA_BASELINE)}
            d = {m: degradation_per_policy(by[m], cells) for m in by}
            if any(v.empty for v in d.values()):
                continue
            test = _drop_test("d", task, f"camera pose, {_mode_words(mode)}",
                              f"{CAMERA_METHOD} loses less than {CAMERA_BASELINE} under held-out camera poses "
                              f"({len(cells)} poses)", CAMERA_METHOD, CAMERA_BASELINE, cells, by, d, level)
            held = {m: _success_rate(by[m], cells) for m in by}
            trained = {m: _success_rate(by[m], [CLEAN]) for m in by}
            extra = (f"success over the held-out poses: {CAMERA_METHOD} {held[CAMERA_METHOD]:.0%}, "
                     f"{CAMERA_BASELINE} {held[CAMERA_BASELINE]:.0%} (untested)")
            at_floor = min(trained.values()) < CAMERA_FLOOR
            floor = (f"success in the training view is {CAMERA_METHOD} {trained[CAMERA_METHOD]:.0%}, "
                     f"{CAMERA_BASELINE} {trained[CAMERA_BASELINE]:.0%}: below {CAMERA_FLOOR:.0%}, "
                     "a drop in success could hardly show") if at_floor else ""
            test["note"] = "; ".join(n for n in (floor, test.get("note", ""), extra) if n)
            (tested,) = _with_holm([test], alpha)
            if at_floor and tested.verdict not in (HOLDS, OPPOSITE):  # the floor takes power, not validity
                tested = replace(tested, verdict=AT_THE_FLOOR)
            out.append(tested)
            out += _camera_return_test(task, mode, cells, by, level, alpha)
    return out


def _camera_return_test(task, mode, cells, by, level, alpha) -> list[ClaimTest]:
    """(d)'s secondary reading: the same paired drop on the episode return, which does not floor where
    success does (the egg's return is minus the rotation error per step, plus the success bonus). Its
    own Holm family: the primary's verdict is not adjusted for it (docs/design-notes.md, "Session 21")."""
    d = {m: degradation_per_policy(by[m], cells, outcome=_OUTCOME[RETURN]) for m in by}
    if any(v.empty for v in d.values()):
        return []
    test = _drop_test("d", task, f"camera pose, {_mode_words(mode)}, episode return (secondary)",
                      f"{CAMERA_METHOD} loses less episode return than {CAMERA_BASELINE} under held-out camera poses "
                      f"({len(cells)} poses)", CAMERA_METHOD, CAMERA_BASELINE, cells, by, d, level, unit=RETURN)
    secondary = "a secondary reading, outside the success test's Holm family"
    test["note"] = "; ".join(n for n in (secondary, test.get("note", "")) if n)
    return _with_holm([test], alpha)


def _success_rate(episodes: pd.DataFrame, cells: list[str]) -> float:
    """The mean over policies of each policy's success over ``cells`` (the held-out poses: the level
    claim (d)'s drop sits on; the training view: where it starts from)."""
    rates = episodes[episodes["cell"].isin(cells)].groupby("policy_digest")["success"].mean()
    return float(rates.mean())


# ---- (e) learning speed ---------------------------------------------------------------------------------

def learning_area(steps, rates, until: float) -> float:
    """Mean of a piecewise-linear curve over [first step, until] (its area divided by the span)."""
    steps, rates = np.asarray(steps, float), np.asarray(rates, float)
    order = np.argsort(steps)
    steps, rates = steps[order], rates[order]
    inside = steps < until
    xs = np.append(steps[inside], until)
    ys = np.append(rates[inside], np.interp(until, steps, rates))
    if len(xs) < 2 or xs[-1] <= xs[0]:
        return float("nan")
    return float(np.trapezoid(ys, xs) / (xs[-1] - xs[0]))


def _runs(curves: pd.DataFrame, column: str) -> pd.DataFrame:
    """One row per run (curve file): method, training seed, variant, last logged step, and its points."""
    rows = []
    for path, run in curves.groupby("curve_csv", sort=True):
        logged = run.dropna(subset=[column])
        rows.append({"curve_csv": path, "method": run["method"].iloc[0], "training_seed": int(run["training_seed"].iloc[0]),
                     "variant": run["variant"].iloc[0], "last_step": float(run["env_steps"].max()),
                     "steps": logged["env_steps"].to_numpy(float), "rates": logged[column].to_numpy(float)})
    return pd.DataFrame(rows)


def learning_claims(curves: pd.DataFrame, task: str, *, level: float = 0.95, alpha: float = 0.05,
                    column: str = "train_success_rate") -> tuple[list[ClaimTest], int | None, list[str]]:
    """Claim (e) on ``task``: m3l's area against each baseline's; the budget B; the runs left out."""
    here = curves[curves["task"] == task]
    if "m3l" not in set(here["method"]) or column not in here:
        return [], None, []
    runs = _runs(here[here["method"].isin(("m3l", *LEARNING_BASELINES))], column)
    runs = runs[runs["steps"].map(len) >= 2]
    if runs.empty:
        return [], None, []
    longest = runs["last_step"].max()
    unfinished = runs[runs["last_step"] < FINISHED_FRACTION * longest]
    runs = runs[runs["last_step"] >= FINISHED_FRACTION * longest]
    left_out = [f"{r.method} s{r.training_seed} (still training: {int(r.last_step):,} of {int(longest):,} steps)"
                for r in unfinished.itertuples()]
    budget = float(runs["last_step"].min())
    runs = runs.assign(area=[learning_area(r.steps, r.rates, budget) for r in runs.itertuples()])
    runs = runs.sort_values(["method", "training_seed"], kind="stable")
    m3l = runs[runs["method"] == "m3l"]
    family = []
    for baseline in LEARNING_BASELINES:
        other = runs[runs["method"] == baseline]
        if other.empty or m3l.empty:
            continue
        family.append(_learning_test(task, baseline, m3l, other, budget, level))
    return _with_holm(family, alpha), int(budget), left_out


def _learning_test(task, baseline, m3l, other, budget, level) -> dict:
    a, b = m3l["area"].to_numpy(), other["area"].to_numpy()
    statement = ("touch-mae is worse than M3L" if baseline == "touch-mae" else f"M3L learns faster than {baseline}")
    base = dict(claim="e", task=task, subject=baseline, baseline=baseline, statement=statement + f" (training success, first {int(budget):,} steps)",
                seeds_m3l=len(a), seeds_other=len(b), values_m3l=_values(a, m3l["training_seed"]),
                values_other=_values(b, other["training_seed"]))
    variants = {m: set(frame["variant"]) for m, frame in (("m3l", m3l), (baseline, other))}
    mixed = [m for m, v in variants.items() if len(v) > 1]
    if mixed:
        return {**base, "effect": float(a.mean() - b.mean()), "low": float("nan"), "high": float("nan"),
                "verdict": NOT_TESTED, "interval": "", "test": "no test", "p": float("nan"),
                "note": f"runs of {', '.join(mixed)} differ in their hyper-parameters: not seeds of one configuration"}
    if len(a) < 2 or len(b) < 2:
        return {**base, "effect": float(a.mean() - b.mean()), "low": float("nan"), "high": float("nan"),
                "verdict": NOT_TESTED, "interval": "", "test": "no test: needs at least 2 finished runs a method",
                "p": float("nan")}
    iv = welch_difference_interval(a, b, level)
    mwu = mann_whitney_u_test(a, b)
    return {**base, "effect": iv.estimate, "low": iv.low, "high": iv.high,
            "interval": f"{level:.0%} Welch t interval over training seeds",
            "test": "Welch t-test over training seeds (two-sided)", "p": welch_t_test(a, b).pvalue,
            "note": f"exact Mann-Whitney p = {fmt_p(mwu.pvalue)}"}


# ---- the section of the paper folder's README ----------------------------------------------------------

def claims_frame(tests: list[ClaimTest]) -> pd.DataFrame:
    return pd.DataFrame([asdict(t) for t in tests], columns=COLUMNS)


_MEASURE = {"a": "mean degradation", "d": "mean drop over the held-out poses",
            "e": "area under the training-success curve"}


def _seeds(n: int) -> str:
    return f"{n} seed{'s' if n != 1 else ''}"


def _amount(value: float, unit: str) -> str:
    """A value in its unit: a success fraction as percentage points, an episode return as it is."""
    if not np.isfinite(value):
        return "n/a"
    return f"{(100 * value if unit == POINTS else value):+.1f}"


def _bullet(t: ClaimTest) -> str:
    interval = (f"[{_amount(t.low, t.unit)}, {_amount(t.high, t.unit)}] ({t.interval})" if np.isfinite(t.low)
                else "(no interval)")
    p = f"p = {fmt_p(t.p)}, Holm p = {fmt_p(t.p_holm)}" if np.isfinite(t.p) else t.test
    note = f" {t.note[0].upper()}{t.note[1:]}." if t.note else ""
    return (f"- **({t.claim}) {t.task}, {t.subject}: {t.verdict}.** {t.statement}: effect {_amount(t.effect, t.unit)} "
            f"{interval}; {p}. Per training seed ({_MEASURE[t.claim]}, {t.unit}): {t.method} {_seeds(t.seeds_m3l)} ({t.values_m3l}), "
            f"{t.baseline} {_seeds(t.seeds_other)} ({t.values_other}).{note}")


def claims_markdown(tests: list[ClaimTest], budget: int | None, left_out: list[str], alpha: float,
                    learning_task: str | None = None) -> list[str]:
    """The README's lines: one bullet per tested comparison, effect in percentage points; a line for
    claim (d), and for (e) on ``learning_task``, when the data allow no test of it yet."""
    lines = ["## Claims", "",
             "Each claim of the paper that these data can test, with the test fixed before the data were seen "
             "(`docs/design-notes.md`, \"Session 15\"; (d): \"Session 16\", its success floor and episode-return reading \"Session 21\"). Effects are in percentage points (in episode return where a bullet says so), positive in the claim's "
             f"direction; a claim holds where its Holm-adjusted p is at most {alpha:g} with that sign. Every number "
             "is in `claims.csv`.", ""]
    if not tests:
        return lines + ["No claim can be tested: the store has no noise episodes of m3l and e2e on one task, no "
                        f"camera-pose episodes of {CAMERA_METHOD} and {CAMERA_BASELINE}, and no finished learning "
                        "curves of m3l and a Fig. 10/11 baseline.", ""]
    waiting = {"d": f"- **(d) hand_egg: not tested yet.** No camera-pose episodes of both {CAMERA_METHOD} and "
                    f"{CAMERA_BASELINE} in the store.",
               "e": (f"- **(e) {learning_task}: not tested yet.** No finished learning curves of "
                     f"{', '.join(LEARNING_BASELINES)} beside m3l's among the store's policies.") if learning_task else None}
    for claim in ("a", "d", "e"):  # (a) on every task, then (d), then (e); a claim with no test says why
        mine = [t for t in tests if t.claim == claim]
        if not mine and waiting.get(claim):
            lines.append(waiting[claim])
        for t in mine:
            lines.append(_bullet(t))
    if budget is not None and any(t.claim == "e" for t in tests):
        lines += ["", f"Learning areas are over the first {budget:,} env steps, the shortest finished run's."]
    if left_out:
        lines += ["", "Left out of (e): " + "; ".join(left_out) + "."]
    return lines + [""]
