"""No import cycle between evaluation and training: training imports evaluation, one way; evaluation
imports training only inside the functions that load a checkpoint (see `m3l_eval.evaluate.loading`)."""

import ast
import subprocess
import sys
from pathlib import Path

import m3l_eval

PACKAGE = Path(m3l_eval.__file__).parent


def _module_level_imports(path: Path) -> set[str]:
    """The modules a file imports at module level (not inside a function or class)."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_evaluate_does_not_import_train_at_module_level():
    offenders = {f"{path.name}: {name}" for path in (PACKAGE / "evaluate").glob("*.py")
                 for name in _module_level_imports(path) if name == "m3l_eval.train" or name.startswith("m3l_eval.train.")}
    assert not offenders, f"evaluate imports train at module level: {sorted(offenders)}"


def test_importing_evaluate_registers_the_checkpoint_loader_without_training():
    code = ("import sys, m3l_eval.evaluate\n"
            "from m3l_eval.evaluate.loading import POLICY_LOADERS\n"
            "print(sorted(POLICY_LOADERS))\n"
            "print(sorted(m for m in sys.modules if m == 'm3l_eval.train' or m.startswith('m3l_eval.train.')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out == ["['.safetensors']", "[]"]


def test_a_missing_loader_error_lists_the_checkpoint_format(tmp_path):
    code = ("from m3l_eval.evaluate import PolicyLoadError, load_policy\n"
            f"open({str(tmp_path / 'p.npz')!r}, 'w').close()\n"
            "try:\n"
            f"    load_policy({str(tmp_path / 'p.npz')!r})\n"
            "except PolicyLoadError as err:\n"
            "    print(err)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "policy files: .safetensors, .zip" in out
