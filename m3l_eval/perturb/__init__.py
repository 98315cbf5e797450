"""Observation and scene perturbations ("factors"), one small module each, in a registry.

A new factor is one module with a `@register_factor("name")` class. The registry finds it: every
module of this package is imported with the package, and so is every module a distribution
installs in the `m3l_eval.factors` entry-point group (`name = "package.module"`), so a factor of
your own needs no edit here.
"""

import importlib
import pkgutil

from m3l_eval.perturb.applicability import applies_to, cell_applies
from m3l_eval.perturb.base import (FACTORS, PLUGIN_FAILURES, Factor, FactorError, ObservationPerturbation,
                                   factor_meaning, get_factor, level_text, register_factor)

ENTRY_POINT_GROUP = "m3l_eval.factors"


def discover_factors() -> None:
    """Import this package's factor modules and the installed factor plugins (once each: a module
    already imported is not run again). A plugin that fails to import is left out and named by the
    unknown-factor error of a protocol that asks for one of its factors."""
    from importlib.metadata import entry_points

    for module in sorted(m.name for m in pkgutil.iter_modules(__path__)):
        importlib.import_module(f"{__name__}.{module}")
    for point in entry_points(group=ENTRY_POINT_GROUP):
        try:
            importlib.import_module(point.value.partition(":")[0])
        except Exception as err:  # someone else's code: one bad plugin must not stop every command
            PLUGIN_FAILURES[point.name] = f"{point.value}: {type(err).__name__}: {err}"
        else:
            PLUGIN_FAILURES.pop(point.name, None)


discover_factors()

__all__ = ["ENTRY_POINT_GROUP", "FACTORS", "Factor", "FactorError", "ObservationPerturbation", "applies_to",
           "cell_applies", "discover_factors", "factor_meaning", "get_factor", "level_text", "register_factor"]
