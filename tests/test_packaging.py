"""Packaging: what pyproject.toml installs is what the package imports; README and CI agree."""

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

import warp

import warpfib.kernels

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_kernels_package_is_the_top_level_kernels_folder():
    assert Path(warpfib.kernels.__file__).resolve().parent == ROOT / "kernels"


def test_console_script_is_declared():
    assert PROJECT["scripts"]["warpfib"] == "warpfib.cli:main"


def _distribution(requirement: str) -> str:
    return re.match(r"[A-Za-z0-9_.-]+", requirement).group(0).lower().replace("_", "-")


def _imported(paths) -> set:
    imported = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                imported.add(node.module.split(".")[0])
    return imported - set(sys.stdlib_module_names) - {"warpfib"}


def _assert_installed(modules, requirements):
    declared = {_distribution(requirement) for requirement in requirements}
    providers = importlib.metadata.packages_distributions()
    for module in sorted(modules):
        assert {d.lower() for d in providers.get(module, [])} & declared, f"{module} is not installed by pyproject.toml"


def test_every_module_the_package_imports_is_installed_by_pyproject():
    """A fresh `pip install -e .` brings every third-party module warpfib and its kernels import;
    warpfib.parallel (several processes) may also import what the `mpi` extra installs."""
    parallel = ROOT / "warpfib" / "parallel"
    core = [
        p for p in [*(ROOT / "warpfib").rglob("*.py"), *(ROOT / "kernels").rglob("*.py")] if parallel not in p.parents
    ]
    _assert_installed(_imported(core), PROJECT["dependencies"])
    _assert_installed(
        _imported(parallel.rglob("*.py")), PROJECT["dependencies"] + PROJECT["optional-dependencies"]["mpi"]
    )


def test_installed_warp_is_in_the_pinned_range():
    """warpfib silences Warp through the 1.20 settings; pyproject.toml pins what was tested."""
    pin = next(r for r in PROJECT["dependencies"] if _distribution(r) == "warp-lang")
    low, high = re.fullmatch(r"warp-lang>=([\d.]+),<([\d.]+)", pin).groups()
    version = tuple(int(part) for part in warp.__version__.split(".")[:2])
    assert tuple(map(int, low.split("."))) <= version < tuple(map(int, high.split(".")))


def test_readme_test_command_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    install, command = "python3 -m pip install -e '.[test,mpi]'", "python3 -m pytest -n 2 -q"
    assert f"{install} && {command}" in readme
    assert ci.strip().splitlines()[-2:] == [install.replace("install -e", "install -q -e"), command]
    assert "python3 -m pip install -e . && warpfib run scenes/ci_settling.toml" in readme
    assert (ROOT / "scenes" / "ci_settling.toml").is_file()
