"""Pure statistics for m3l-eval: intervals, seed aggregates, bootstrap, tests, curve summaries.

Small functions over counts and arrays (numpy + scipy only; nothing else of
m3l_eval is imported here). One concern per module:

* :mod:`.intervals` - binomial proportion intervals (Wilson, Clopper-Pearson, Jeffreys).
* :mod:`.seeds` - per-seed success rates, their mean and its Student-t interval.
* :mod:`.bootstrap` - IQM and probability of improvement with stratified-bootstrap intervals.
* :mod:`.paired` - clean vs perturbed on the same episode seeds (McNemar, Newcombe).
* :mod:`.compare` - two methods: Welch, Mann-Whitney, Fisher, Newcombe difference.
* :mod:`.multiplicity` - Holm and Benjamini-Hochberg adjusted p-values.
* :mod:`.curves` - robustness-curve summaries over severity levels.
* :mod:`.planning` - sample sizes and simulated power.
* :mod:`.gate` - the CI regression gate, unpaired (counts against a baseline rate).
* :mod:`.paired_gate` - the CI regression gate, paired per episode seed (McNemar, Tango, power).
"""

from ._common import Interval, TestResult
from .bootstrap import (
    iqm,
    iqm_interval,
    probability_of_improvement,
    probability_of_improvement_interval,
)
from .compare import (
    fisher_exact_test,
    mann_whitney_u_test,
    newcombe_difference_interval,
    welch_difference_interval,
    welch_t_test,
)
from .curves import (
    WorstCell,
    breaking_severity,
    normalized_auc,
    normalized_auc_relative_to_clean,
    worst_cell,
)
from .gate import CellVerdict, gate_cells, gate_power, regression_pvalue
from .intervals import (
    binomial_interval,
    binomial_interval_bounds,
    clopper_pearson_interval,
    clopper_pearson_lower_bound,
    jeffreys_interval,
    wilson_interval,
)
from .multiplicity import adjust_pvalues, benjamini_hochberg_adjust, holm_adjust, reject
from .paired import (
    PairedCounts,
    mcnemar_exact_test,
    newcombe_paired_difference_interval,
    paired_counts,
)
from .paired_gate import (
    PairedCellVerdict,
    mcnemar_drop_pvalue,
    paired_discordance,
    paired_drop_for_power,
    paired_drop_upper_bound,
    paired_gate_cells,
    paired_gate_power,
    paired_trials_for_power,
)
from .planning import (
    SeedEpisodePlan,
    episodes_per_condition_independent,
    episodes_per_condition_paired,
    seed_episode_plans,
    seeds_for_standard_error,
    simulate_power_independent,
    simulate_power_paired,
    standard_error_of_seed_mean,
)
from .seeds import SeedSummary, per_seed_success_rate, seed_mean_interval, seed_mean_std

__all__ = [
    "CellVerdict",
    "Interval",
    "PairedCellVerdict",
    "PairedCounts",
    "SeedEpisodePlan",
    "SeedSummary",
    "TestResult",
    "WorstCell",
    "adjust_pvalues",
    "benjamini_hochberg_adjust",
    "binomial_interval",
    "binomial_interval_bounds",
    "breaking_severity",
    "clopper_pearson_interval",
    "clopper_pearson_lower_bound",
    "episodes_per_condition_independent",
    "episodes_per_condition_paired",
    "fisher_exact_test",
    "gate_cells",
    "gate_power",
    "holm_adjust",
    "iqm",
    "iqm_interval",
    "jeffreys_interval",
    "mann_whitney_u_test",
    "mcnemar_drop_pvalue",
    "mcnemar_exact_test",
    "newcombe_difference_interval",
    "newcombe_paired_difference_interval",
    "normalized_auc",
    "normalized_auc_relative_to_clean",
    "paired_counts",
    "paired_discordance",
    "paired_drop_for_power",
    "paired_drop_upper_bound",
    "paired_gate_cells",
    "paired_gate_power",
    "paired_trials_for_power",
    "per_seed_success_rate",
    "probability_of_improvement",
    "probability_of_improvement_interval",
    "regression_pvalue",
    "reject",
    "seed_episode_plans",
    "seed_mean_interval",
    "seed_mean_std",
    "seeds_for_standard_error",
    "simulate_power_independent",
    "simulate_power_paired",
    "standard_error_of_seed_mean",
    "welch_difference_interval",
    "welch_t_test",
    "wilson_interval",
]
