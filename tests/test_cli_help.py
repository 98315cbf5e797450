"""Help texts list the registries' own names (methods, factors), filled in only when help is shown."""

import subprocess
import sys

import pytest

from m3l_eval.cli import main


def test_run_help_lists_the_factor_registry(capsys, monkeypatch):
    from m3l_eval.perturb import FACTORS

    monkeypatch.setitem(FACTORS, "toy_factor", FACTORS["gaussian_noise"])  # a factor registered later is listed too
    monkeypatch.setenv("COLUMNS", "400")
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert f"its axes vary the factors {', '.join(FACTORS)}" in out and "toy_factor" in out


def test_help_that_lists_no_methods_imports_no_torch():
    code = ("import sys\n"
            "from m3l_eval.cli import main\n"
            "for argv in (['--help'], ['run', '--help']):\n"
            "    try:\n"
            "        main(argv)\n"
            "    except SystemExit:\n"
            "        pass\n"
            "print('torch' in sys.modules, file=sys.stderr)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stderr.strip().splitlines()[-1] == "False"
