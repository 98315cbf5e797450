"""Reports drawn from the results store.

* :mod:`.tables` - the terminal table of the sweep commands (the per-cell summary of :mod:`.analysis`).
* :mod:`.analysis` - analysis tables (pure pandas over the episodes + :mod:`m3l_eval.stats`); its
  ``cell_table`` is the one per-cell summary every table, figure, console line and model card reads.
* :mod:`.intervals` - which interval a figure draws (one kind per figure) and the words naming it.
* :mod:`.plots` - matplotlib figures, each from the table that backs it.
* :mod:`.build` - the report folder (README.md, index.html, CSV/LaTeX tables, PNG/PDF figures).
* :mod:`.paper` - the M3L appendix figures (``m3l-eval figures``).
* :mod:`.gate` - the CI regression gate's baselines and verdicts (``m3l-eval regress``).
* :mod:`.gate_run` - ``m3l-eval regress`` as one call: inputs resolved, the gate run, its lines.
* :mod:`.plan` - ``m3l-eval plan``.
* :mod:`.folders` - which output folders and files may be written (checked before any work), and
  the markers that record which store a folder was drawn from.
* :mod:`.examples`, :mod:`.reconstructions`, :mod:`.learning` - the parts that render tasks, load
  checkpoints or read learning-curve files.

Only :mod:`.tables` (with the analysis it reads) is imported here, so the sweep commands do not load
matplotlib; import the others directly.
"""

from m3l_eval.report.tables import format_cell_table, sweep_cells

__all__ = ["format_cell_table", "sweep_cells"]
