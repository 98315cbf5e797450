"""Planning time for a 100k-cell protocol (the issue's target: under a second; it was quadratic).

Run: pytest tests/benchmarks/test_plan_speed.py --benchmark-only --benchmark-columns=min,mean,rounds
"""

import itertools

from m3l_eval.evaluate import parse_protocol, plan_sweep
from m3l_eval.store import ResultsStore

CELLS = 100_000
PROTOCOL = parse_protocol({"name": "bench-plan", "task": "insertion", "episodes": 1,
                           "axes": {"v": {"factor": "gaussian_noise", "modality": "vision",
                                          "levels": [i * 1e-6 for i in range(1, CELLS + 1)]}}})
_counter = itertools.count()


def test_plan_100k_cells(benchmark, tmp_path):
    def plan():
        with ResultsStore(tmp_path / f"plan{next(_counter)}.sqlite") as store:
            return plan_sweep(PROTOCOL, ["random"], store, log=lambda line: None)

    result = benchmark.pedantic(plan, rounds=3, iterations=1)
    assert len(result.chunks) == CELLS + 1  # the clean cell too
    assert benchmark.stats.stats.min < 1.0, "planning 100k cells should take under a second"
