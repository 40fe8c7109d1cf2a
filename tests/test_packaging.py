from pathlib import Path

import warpfib.kernels

ROOT = Path(__file__).resolve().parents[1]


def test_kernels_package_is_the_top_level_kernels_folder():
    assert Path(warpfib.kernels.__file__).resolve().parent == ROOT / "kernels"


def test_console_script_is_declared():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["scripts"]["warpfib"] == "warpfib.cli:main"
