"""Hostile and extreme scenes: every one is refused before anything runs, by `check` and by
`run` alike, with exit status 2 and one line naming the key; none prints a traceback and none
takes more than CASE_SECONDS. Fluid-only runs that diverge stop with status 3 naming the step."""

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from warpfib import preflight
from warpfib.cli import main
from warpfib.markers import cylinder_template, sphere_template
from warpfib.scene import Particles, Scene
from warpfib.simulation import Simulation

CASE_SECONDS = 10
SCENES = Path(__file__).resolve().parents[1] / "scenes"
HUGE = "9" * 400  # a 400-digit integer
TWO_CYLINDERS = [("[12.0, 6.0, 8.0]", "[1.0, 0.0, 0.0]"), ("[12.0, 6.0, 16.0]", "[1.0, 0.0, 0.0]")]

# Two cylinders (d = 4, l = 12) in a closed 24 x 12 x 24 box, as raw TOML values by section.
BASE = {
    "domain": {"size": "[24, 12, 24]", "faces": '{ x = "wall", y = "wall", z = "wall" }'},
    "fluid": {"tau": "0.8"},
    "groups": {"Ar": "4.15"},
    "particles": {"shape": '"cylinder"', "diameter": "4", "aspect": "3", "gamma": "1.25"},
    "output": {"interval": "5", "dir": '"out"'},
    "run": {"steps": "10"},
}


def toml(changes=(), poses=TWO_CYLINDERS) -> str:
    """BASE with changes {"section.key": raw TOML value, or None to drop the key}; poses are the
    [[particles.list]] entries (position, axis), none for random placement or no particles."""
    sections = {name: dict(keys) for name, keys in BASE.items()}
    for path, value in dict(changes).items():
        section, key = path.rsplit(".", 1)
        sections.setdefault(section, {})
        if value is None:
            sections[section].pop(key, None)
        else:
            sections[section][key] = value
    lines = []
    for name, keys in sections.items():
        if name == "particles" and not keys:
            continue
        lines += [f"[{name}]", *(f"{key} = {value}" for key, value in keys.items()), ""]
    if sections["particles"]:
        for position, axis in poses:
            lines += ["[[particles.list]]", f"position = {position}", f"axis = {axis}", ""]
    return "\n".join(lines)


def fluid_only(**changes) -> dict:
    """Changes to BASE that leave a fluid without particles, then `changes` ("section__key")."""
    drop = {f"particles.{k}": None for k in BASE["particles"]} | {"groups.Ar": None}
    return drop | {k.replace("__", "."): v for k, v in changes.items()}


UNITS = {"units.viscosity": "1e-6", "units.density": "1000.0", "units.diameter": "4e-4"}
G_SI = {"groups.Ar": None, "gravity.g_si": "[0.0, 0.0, -9.81]"}
FLEXIBLE = {"particles.rigid": "false", "particles.bending_stiffness": "100.0"}
RANDOM = {"particles.count": "4", "particles.seed": "1"}
FLOW = {"domain.faces": '{ x = "periodic", y = "wall", z = "wall" }', "flow.superficial_velocity": "0.01"}
BIG_BOX = {"domain.size": "[811, 811, 811]"}
SPHERES = {"particles.shape": '"sphere"', "particles.aspect": None, "particles.diameter": "2"}
# an impeller (D = 8) at the height of the lower cylinder, whose middle its hub cuts through
IMPELLER = {
    "impeller.diameter": "8",
    "impeller.steps_per_revolution": "600",
    "impeller.clearance": "8",
    "impeller.blade_width": "2.5",
    "impeller.blade_thickness": "2",
    "impeller.hub_diameter": "3",
    "impeller.shaft_diameter": "3",
}

# case: (changes to BASE, poses, a fragment the one line must hold: the key it names)
CASES = {
    # numbers past any bound: overflow, nan and infinities, huge integers
    "tau 1e300": ({"fluid.tau": "1e300"}, TWO_CYLINDERS, "fluid.tau = 1e+300"),
    "tau nan": ({"fluid.tau": "nan"}, TWO_CYLINDERS, "fluid.tau = nan"),
    "tau inf": ({"fluid.tau": "inf"}, TWO_CYLINDERS, "fluid.tau = inf"),
    "tau 400 digits": ({"fluid.tau": HUGE}, TWO_CYLINDERS, "fluid.tau = 9.999e+399"),
    "tau 1e29 with Ar": ({"fluid.tau": "1e29"}, TWO_CYLINDERS, "groups.Ar = 4.15"),
    "diameter 1e300": ({"particles.diameter": "1e300"}, TWO_CYLINDERS, "particles.diameter = 1e+300"),
    "diameter nan": ({"particles.diameter": "nan"}, TWO_CYLINDERS, "particles.diameter = nan"),
    "diameter 1e-300": ({"particles.diameter": "1e-300"}, TWO_CYLINDERS, "particles.diameter = 1e-300"),
    "diameter 400 digits": ({"particles.diameter": HUGE}, TWO_CYLINDERS, "particles.diameter"),
    "aspect 1e300": ({"particles.aspect": "1e300"}, TWO_CYLINDERS, "particles.aspect = 1e+300"),
    "aspect -inf": ({"particles.aspect": "-inf"}, TWO_CYLINDERS, "particles.aspect = -inf"),
    "gamma 1e300": ({"particles.gamma": "1e300"}, TWO_CYLINDERS, "particles.gamma = 1e+300"),
    "gamma inf": ({"particles.gamma": "inf"}, TWO_CYLINDERS, "particles.gamma = inf"),
    "gamma nan": ({"particles.gamma": "nan"}, TWO_CYLINDERS, "particles.gamma = nan"),
    "Ar 1e300": ({"groups.Ar": "1e300"}, TWO_CYLINDERS, "groups.Ar = 1e+300"),
    "Ar inf": ({"groups.Ar": "inf"}, TWO_CYLINDERS, "groups.Ar = inf"),
    "Ar 1e-300": ({"groups.Ar": "1e-300"}, TWO_CYLINDERS, "groups.Ar = 1e-300"),
    "Ar 1e29 light": ({"groups.Ar": "1e29", "particles.gamma": "1.0000000001"}, TWO_CYLINDERS, "groups.Ar = 1e+29"),
    "sigma 1e300": (
        FLEXIBLE | {"particles.bending_stiffness": None, "groups.sigma": "1e300"},
        TWO_CYLINDERS,
        "groups.sigma = 1e+300",
    ),
    "sigma 1e-300": (
        FLEXIBLE | {"particles.bending_stiffness": None, "groups.sigma": "1e-300"},
        TWO_CYLINDERS,
        "groups.sigma = 1e-300",
    ),
    "EI inf": (FLEXIBLE | {"particles.bending_stiffness": "inf"}, TWO_CYLINDERS, "particles.bending_stiffness = inf"),
    "EI 1e300": (FLEXIBLE | {"particles.bending_stiffness": "1e300"}, TWO_CYLINDERS, "particles.bending_stiffness"),
    "chi 1e-300": (
        FLOW | FLEXIBLE | {"groups.Ar": None, "particles.bending_stiffness": None, "groups.chi": "1e-300"},
        [("[12.0, 6.0, 12.0]", "[1.0, 0.0, 0.0]")],
        "groups.chi = 1e-300",
    ),
    "g 1e300": ({"groups.Ar": None, "gravity.g": "[0.0, 0.0, 1e300]"}, TWO_CYLINDERS, "gravity.g = [0, 0, 1e+300]"),
    "g nan": ({"groups.Ar": None, "gravity.g": "[nan, 0.0, 0.0]"}, TWO_CYLINDERS, "gravity.g = [nan, 0, 0]"),
    "g_si overflow": (UNITS | G_SI | {"gravity.g_si": "[0.0, 0.0, -1e300]"}, TWO_CYLINDERS, "gravity.g_si"),
    "g_si inf": (UNITS | G_SI | {"gravity.g_si": "[0.0, 0.0, -inf]"}, TWO_CYLINDERS, "gravity.g_si"),
    "g_si beyond float32": (
        UNITS | G_SI | {"units.viscosity": "1e-12", "gravity.g_si": "[0.0, 0.0, -1e30]"},
        TWO_CYLINDERS,
        "gravity.g_si = [0, 0, -1e+30]",
    ),
    "units.diameter 1e-300": (UNITS | G_SI | {"units.diameter": "1e-300"}, TWO_CYLINDERS, "units.diameter = 1e-300"),
    "units.diameter 1e300": (UNITS | G_SI | {"units.diameter": "1e300"}, TWO_CYLINDERS, "units.diameter = 1e+300"),
    "units.diameter 1e29": (UNITS | G_SI | {"units.diameter": "1e29"}, TWO_CYLINDERS, "units.diameter = 1e+29"),
    "units.viscosity 1e-300": (UNITS | G_SI | {"units.viscosity": "1e-300"}, TWO_CYLINDERS, "units.viscosity = 1e-300"),
    "units.viscosity nan": (UNITS | G_SI | {"units.viscosity": "nan"}, TWO_CYLINDERS, "units.viscosity = nan"),
    "units.density inf": (UNITS | G_SI | {"units.density": "inf"}, TWO_CYLINDERS, "units.density = inf"),
    "units.density 0": (UNITS | G_SI | {"units.density": "0.0"}, TWO_CYLINDERS, "units.density = 0"),
    "size 400 digits": ({"domain.size": f"[{HUGE}, 12, 24]"}, TWO_CYLINDERS, "domain.size = [9.999e+399, 12, 24]"),
    "size 2^31": ({"domain.size": "[2147483648, 12, 24]"}, TWO_CYLINDERS, "domain.size = [2147483648, 12, 24]"),
    "size float": ({"domain.size": "[24.0, 12, 24]"}, TWO_CYLINDERS, "domain.size = [24, 12, 24]"),
    "size_d 1e300": ({"domain.size": None, "domain.size_d": "[1e300, 3, 6]"}, TWO_CYLINDERS, "domain.size_d = [1e+300"),
    "size_d nan": ({"domain.size": None, "domain.size_d": "[nan, 3, 6]"}, TWO_CYLINDERS, "domain.size_d = [nan"),
    "steps 400 digits": ({"run.steps": HUGE}, TWO_CYLINDERS, "run.steps = 9.999e+399"),
    "steps 2^31": ({"run.steps": "2147483648"}, TWO_CYLINDERS, "run.steps = 2147483648"),
    "steps 2^31 - 1": ({"run.steps": "2147483647"}, TWO_CYLINDERS, "run.steps = 2147483647"),
    "steps 0": ({"run.steps": "0"}, TWO_CYLINDERS, "run.steps = 0"),
    "steps 1.5": ({"run.steps": "1.5"}, TWO_CYLINDERS, "run.steps = 1.5"),
    "steps inf": ({"run.steps": "inf"}, TWO_CYLINDERS, "run.steps = inf"),
    "interval 400 digits": ({"output.interval": HUGE}, TWO_CYLINDERS, "output.interval = 9.999e+399"),
    "interval 0": ({"output.interval": "0"}, TWO_CYLINDERS, "output.interval = 0"),
    "checkpoint huge": ({"output.checkpoint": "10" + "0" * 30}, TWO_CYLINDERS, "output.checkpoint = 1.000e+31"),
    "checkpoint not a multiple": ({"output.checkpoint": "7"}, TWO_CYLINDERS, "output.checkpoint = 7"),
    "iterations 1e6": ({"forcing.iterations": "1000000"}, TWO_CYLINDERS, "forcing.iterations = 1000000"),
    "iterations 400 digits": ({"forcing.iterations": HUGE}, TWO_CYLINDERS, "forcing.iterations = 9.999e+399"),
    "iterations 0": ({"forcing.iterations": "0"}, TWO_CYLINDERS, "forcing.iterations = 0"),
    "marker spacing 1e300": ({"forcing.marker_spacing": "1e300"}, TWO_CYLINDERS, "forcing.marker_spacing = 1e+300"),
    "marker spacing nan": ({"forcing.marker_spacing": "nan"}, TWO_CYLINDERS, "forcing.marker_spacing = nan"),
    "contacts.k 1e300": ({"contacts.k": "1e300"}, TWO_CYLINDERS, "contacts.k = 1e+300"),
    "contacts.kn nan": ({"contacts.kn": "nan"}, TWO_CYLINDERS, "contacts.kn = nan"),
    "contacts.delta_d inf": ({"contacts.delta_d": "inf"}, TWO_CYLINDERS, "contacts.delta_d = inf"),
    "contacts.lam negative": ({"contacts.lam": "-1.0"}, TWO_CYLINDERS, "contacts.lam = -1"),
    "contacts.kt 400 digits": ({"contacts.kt": HUGE}, TWO_CYLINDERS, "contacts.kt = 9.999e+399"),
    "flow 1e300": (FLOW | {"flow.superficial_velocity": "1e300"}, TWO_CYLINDERS, "flow.superficial_velocity = 1e+300"),
    "flow nan": (FLOW | {"flow.superficial_velocity": "nan"}, TWO_CYLINDERS, "flow.superficial_velocity = nan"),
    "flow past sound": (FLOW | {"flow.superficial_velocity": "0.6"}, TWO_CYLINDERS, "flow.superficial_velocity = 0.6"),
    "position 1e300": ({}, [("[1e300, 6.0, 8.0]", "[1.0, 0.0, 0.0]")], "particles.list[0].position = [1e+300, 6, 8]"),
    "position nan": ({}, [("[nan, 6.0, 8.0]", "[1.0, 0.0, 0.0]")], "particles.list[0].position = [nan, 6, 8]"),
    "axis 1e200": ({}, [("[12.0, 6.0, 8.0]", "[1e200, 1e200, 0.0]")], "particles.list[0].axis = [1e+200, 1e+200, 0]"),
    "axis nan": ({}, [("[12.0, 6.0, 8.0]", "[nan, 1.0, 0.0]")], "particles.list[0].axis = [nan, 1, 0]"),
    "axis zero": ({}, [("[12.0, 6.0, 8.0]", "[0.0, 0.0, 0.0]")], "particles.list[0].axis = [0, 0, 0]"),
    "count 1e12": (RANDOM | {"particles.count": "1000000000000"}, [], "particles.count = 1000000000000"),
    "count 400 digits": (RANDOM | {"particles.count": HUGE}, [], "particles.count = 9.999e+399"),
    "count 0": (RANDOM | {"particles.count": "0"}, [], "particles.count = 0"),
    "count 20000 in a small box": (RANDOM | {"particles.count": "20000"}, [], "particles.count = 20000"),
    "count past jamming": (RANDOM | {"particles.count": "11"}, [], "particles.count = 11"),
    "count finds no room": (RANDOM | {"particles.count": "8"}, [], "particles.count = 8"),
    "seed -1": (RANDOM | {"particles.seed": "-1"}, [], "particles.seed = -1"),
    "seed 400 digits": (RANDOM | {"particles.seed": HUGE}, [], "particles.seed = 9.999e+399"),
    "segments 400 digits": (FLEXIBLE | {"particles.segments": HUGE}, TWO_CYLINDERS, "particles.segments = 9.999e+399"),
    "segments 2": (FLEXIBLE | {"particles.segments": "2"}, TWO_CYLINDERS, "particles.segments = 2"),
    # arithmetic on inputs that leaves nothing to build
    "flexible aspect 0.01": (FLEXIBLE | {"particles.aspect": "0.01"}, TWO_CYLINDERS, "particles.rigid = false"),
    "flexible default segments < 3": (
        FLEXIBLE | {"particles.aspect": "1.25"},
        TWO_CYLINDERS,
        "particles.rigid = false",
    ),
    "flexible 1 segment long": (FLEXIBLE | {"particles.aspect": "0.5"}, TWO_CYLINDERS, "l = 2 cells"),
    # speeds the lattice cannot carry
    "wall at the sound speed": (
        {"domain.wall_velocity": '{ "z+" = [0.58, 0.0, 0.0] }'},
        TWO_CYLINDERS,
        "domain.wall_velocity.z+ = [0.58, 0, 0]",
    ),
    "wall 1e300": ({"domain.wall_velocity": '{ "z+" = [1e300, 0.0, 0.0] }'}, TWO_CYLINDERS, "domain.wall_velocity.z+"),
    "wall nan": ({"domain.wall_velocity": '{ "z+" = [nan, 0.0, 0.0] }'}, TWO_CYLINDERS, "domain.wall_velocity.z+"),
    "fluid wall past sound": (
        fluid_only(domain__wall_velocity='{ "z+" = [0.5, 0.5, 0.0] }'),
        [],
        "domain.wall_velocity.z+ = [0.5, 0.5, 0]",
    ),
    # grids past 32-bit indexing or past the memory of this machine
    "grid past 32-bit fp32": (fluid_only(domain__size="[1000, 1000, 1000]"), [], "domain.size = [1000, 1000, 1000]"),
    "grid past 32-bit fp16": (
        fluid_only(domain__size="[1100, 1000, 1000]", fluid__storage='"fp16"'),
        [],
        "domain.size = [1100, 1000, 1000]",
    ),
    "grid past 32-bit by size_d": (
        {"domain.size": None, "domain.size_d": "[250, 250, 250]"},
        TWO_CYLINDERS,
        "domain.size_d = [250, 250, 250]",
    ),
    "grid past memory": (
        BIG_BOX,
        TWO_CYLINDERS,
        "domain.size = [811, 811, 811] (811 x 811 x 811 cells) is not allowed on",
    ),
    "grid past memory fp16": (
        fluid_only(domain__size="[1000, 1000, 1000]", fluid__storage='"fp16"'),
        [],
        "domain.size = [1000, 1000, 1000]",
    ),
    "markers past 32-bit": (
        SPHERES | {"domain.size": "[2500, 401, 401]", "particles.diameter": "400", "forcing.marker_spacing": "0.2"},
        [(f"[{200 + 410 * i}.0, 200.5, 200.5]", "[1.0, 0.0, 0.0]") for i in range(6)],
        "particles: about",
    ),
    "contacts reach past a periodic axis": (
        SPHERES
        | {
            "domain.size": "[4, 12, 24]",
            "contacts.delta_d": "2.0",
            "domain.faces": '{ x = "periodic", y = "wall", z = "wall" }',
        },
        [("[2.0, 6.0, 8.0]", "[1.0, 0.0, 0.0]")],
        "the periodic x axis of 4 cells",
    ),
    # strings: NUL bytes, control characters, wrong types
    "dir with NUL": ({"output.dir": '"out\\u0000put"'}, TWO_CYLINDERS, 'output.dir = "out\\u0000put"'),
    "dir empty": ({"output.dir": '""'}, TWO_CYLINDERS, 'output.dir = ""'),
    "dir a number": ({"output.dir": "3"}, TWO_CYLINDERS, "output.dir = 3"),
    "collision with NUL": ({"fluid.collision": '"trt\\u0000"'}, TWO_CYLINDERS, 'fluid.collision = "trt\\u0000"'),
    "shape with newline": ({"particles.shape": '"cylinder\\n"'}, TWO_CYLINDERS, 'particles.shape = "cylinder\\n"'),
    "face with NUL": (
        {"domain.faces": '{ x = "wall\\u0000", y = "wall", z = "wall" }'},
        TWO_CYLINDERS,
        'domain.faces.x = "wall\\u0000"',
    ),
    "key with newline": ({'run."steps\\nsteps"': "1"}, TWO_CYLINDERS, 'unknown key run."steps\\nsteps"'),
    "section with NUL": ({'"run\\u0000".steps': "1"}, TWO_CYLINDERS, 'unknown section ["run\\u0000"]'),
    "storage long string": ({"fluid.storage": '"' + "x" * 5000 + '"'}, TWO_CYLINDERS, 'fluid.storage = "xxx'),
    "storage a table": ({"fluid.storage": "{ a = 1 }"}, TWO_CYLINDERS, "fluid.storage = {a = 1}"),
    "tau a string": ({"fluid.tau": '"0.8"'}, TWO_CYLINDERS, 'fluid.tau = "0.8"'),
    "tau a bool": ({"fluid.tau": "true"}, TWO_CYLINDERS, "fluid.tau = true"),
    "rigid a string": ({"particles.rigid": '"no"'}, TWO_CYLINDERS, 'particles.rigid = "no"'),
    "size too short": ({"domain.size": "[24, 12]"}, TWO_CYLINDERS, "domain.size = [24, 12]"),
    "run not a table": ({"fluid.run": "1"}, TWO_CYLINDERS, "unknown key fluid.run"),
    # output directories that cannot be made or written
    "dir is a file": (
        {"output.dir": '"a_file"'},
        TWO_CYLINDERS,
        'output.dir = "a_file" is not allowed: a_file is not a directory',
    ),
    "dir below a file": ({"output.dir": '"a_file/run"'}, TWO_CYLINDERS, 'output.dir = "a_file/run"'),
    "dir name too long": ({"output.dir": '"' + "n" * 300 + '"'}, TWO_CYLINDERS, "is longer than"),
    "dir holds a directory series.h5": ({"output.dir": '"busy"'}, TWO_CYLINDERS, "busy/series.h5 is in the way"),
    # placement and structure
    "listed overlap": (
        {},
        [("[12.0, 6.0, 8.0]", "[1.0, 0.0, 0.0]")] * 2,
        "particles.list[0] and particles.list[1] overlap",
    ),
    "listed outside": ({}, [("[30.0, 6.0, 8.0]", "[1.0, 0.0, 0.0]")], "particles.list[0].position = [30, 6, 8]"),
    "count and list": (RANDOM, TWO_CYLINDERS, "exactly one of particles.count"),
    "diameter below a cell": ({"particles.diameter": "0.5"}, TWO_CYLINDERS, "particles.diameter = 0.5"),
    "impeller through a particle": (
        IMPELLER,
        TWO_CYLINDERS,
        "particle 0 (centre [12.0, 6.0, 8.0]) overlaps the impeller",
    ),
}
for special in ("/proc", "/sys"):  # file systems that take no new directories, where the system has them
    if Path(special).is_dir():
        CASES[f"dir in {special}"] = (
            {"output.dir": f'"{special}/warpfib-run"'},
            TWO_CYLINDERS,
            f'output.dir = "{special}/warpfib-run" is not allowed: cannot make a directory',
        )
TEXT_CASES = {  # scene files that are not TOML tables at all
    "5000-digit integer": ("[run]\nsteps = 1" + "0" * 5000 + "\n", "not valid TOML: a whole number has more than"),
    "nested too deeply": (
        "a = " + "[" * 5000 + "]" * 5000 + "\n",
        "not valid TOML: arrays or tables nested too deeply",
    ),
    "raw NUL": ('[output]\ndir = "a\0b"\n', "not valid TOML"),
    "not UTF-8": (b"\xff\xfe[run]\n", "not UTF-8 text: byte 0xff at offset 0"),
}
OPTION_CASES = {  # (run options, fragment): a valid scene with bad command-line options
    "device unknown": (["--device", "cuda:9"], '--device = "cuda:9" is not allowed'),
    "device misspelt": (["--device", "gpu"], '--device = "gpu" is not allowed'),
    "steps 0": (["--steps", "0"], "--steps = 0 is not allowed"),
    "steps past int32": (["--steps", "4294967296"], "--steps = 4294967296 is not allowed"),
    "out is a file": (["--out", "a_file"], '--out = "a_file" is not allowed: a_file is not a directory'),
}


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A working directory with a file and a run directory whose series.h5 is a directory, in the way."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a directory")
    (tmp_path / "busy" / "series.h5").mkdir(parents=True)
    return tmp_path


@pytest.fixture
def deadline():
    """Fails a case that runs past CASE_SECONDS instead of letting it hang."""

    def expire(signum, frame):
        raise TimeoutError(f"a case ran past {CASE_SECONDS} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
    yield
    signal.setitimer(signal.ITIMER_REAL, 0)
    signal.signal(signal.SIGALRM, previous)


def refused(command, capsys, fragment):
    """Run the CLI in-process: exit 2, nothing on stdout, one line on stderr naming `fragment`."""
    assert main(command) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith("warpfib: "), err
    assert fragment in err, err
    return err


def test_the_table_covers_every_class():
    assert len(CASES) + len(TEXT_CASES) + len(OPTION_CASES) >= 100


@pytest.mark.parametrize("command", ["check", "run"])
@pytest.mark.parametrize("case", CASES)
def test_hostile_scene_is_refused_in_one_line(case, command, workdir, capsys, deadline):
    changes, poses, fragment = CASES[case]
    path = workdir / "scene.toml"
    path.write_text(toml(changes, poses), encoding="utf-8")
    refused([command, str(path)] + (["--quiet"] if command == "run" else []), capsys, fragment)
    assert not (workdir / "out").exists()  # nothing was written


@pytest.mark.parametrize("command", ["check", "run"])
@pytest.mark.parametrize("case", TEXT_CASES)
def test_scene_file_that_is_no_toml_is_refused_in_one_line(case, command, workdir, capsys, deadline):
    text, fragment = TEXT_CASES[case]
    path = workdir / "scene.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
    refused([command, str(path)], capsys, fragment)


@pytest.mark.parametrize("case", OPTION_CASES)
def test_bad_run_option_is_refused_in_one_line(case, workdir, capsys, deadline):
    options, fragment = OPTION_CASES[case]
    path = workdir / "scene.toml"
    path.write_text(toml(), encoding="utf-8")
    refused(["run", str(path), "--quiet", *options], capsys, fragment)
    assert not (workdir / "out").exists()


def test_the_base_scene_passes_check_and_its_variants_are_valid_where_they_should_be(workdir, capsys):
    path = workdir / "scene.toml"
    for changes in ({}, RANDOM, UNITS | G_SI, FLEXIBLE, FLOW, {"domain.wall_velocity": '{ "z+" = [0.57, 0.0, 0.0] }'}):
        path.write_text(toml(changes, [] if "particles.count" in changes else TWO_CYLINDERS), encoding="utf-8")
        assert main(["check", str(path)]) == 0, capsys.readouterr().err
    assert "memory estimate" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["check", "{scene}"], "fluid.tau = inf"),
        (["run", "{scene}", "--quiet"], "fluid.tau = inf"),
        (
            ["run", str(SCENES / "ci_settling.toml"), "--quiet", "--out", "{workdir}/a_file"],
            "a_file is not a directory",
        ),
    ],
)
def test_no_traceback_reaches_the_terminal(args, fragment, workdir):
    """In a fresh interpreter, as a user runs it; Warp's own start-up notes are not ours to count."""
    scene = workdir / "scene.toml"
    scene.write_text(toml({"fluid.tau": "inf"}), encoding="utf-8")
    command = [a.format(scene=scene, workdir=workdir) for a in args]
    done = subprocess.run(
        [sys.executable, "-m", "warpfib.cli", *command],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=workdir,
        check=False,
    )
    assert done.returncode == 2
    assert "Traceback" not in done.stderr + done.stdout
    ours = [line for line in done.stderr.splitlines() if line.startswith("warpfib:")]
    assert len(ours) == 1 and fragment in ours[0], done.stderr


def test_memory_beyond_the_device_is_refused_by_check_and_run_before_allocating(workdir, capsys, monkeypatch):
    monkeypatch.setattr(preflight, "free_memory", lambda device: 10**6)  # a device with 1 MB free
    built = []
    monkeypatch.setattr("warpfib.run.Simulation", lambda *args, **kwargs: built.append(args))
    scene = SCENES / "ci_settling.toml"
    for command in (["check", str(scene)], ["run", str(scene), "--quiet", "--out", "run"]):
        err = refused(command, capsys, "domain.size_d = [6, 3, 6] (36 x 18 x 36 cells) is not allowed on cpu")
        assert re.search(
            r"a run needs about 4\.\d+ MB there \(populations 3\.55 MB, .*\), more than the 1 MB free", err
        )
    assert built == [] and not (workdir / "run").exists()


def test_memory_estimate_holds_the_arrays_a_run_allocates():
    """The estimate against the bytes of every Warp array the simulation holds (in its objects
    and in the Warp structs they hold)."""

    def held(obj, seen):
        if id(obj) in seen:
            return 0
        seen.add(id(obj))
        if isinstance(obj, wp.array):
            return obj.capacity
        if isinstance(obj, (list, tuple)):
            return sum(held(o, seen) for o in obj)
        if any(c.__module__.startswith("warpfib") for c in type(obj).__mro__) and hasattr(obj, "__dict__"):
            return sum(held(v, seen) for v in vars(obj).values())
        return 0

    for name in ("ci_settling", "bed_d6", "ci_microchannel"):
        scene = Scene.load(SCENES / f"{name}.toml")
        estimate = sum(preflight.memory_estimate(scene).values())
        actual = held(Simulation(scene, "cpu"), set())
        assert actual <= estimate <= 1.1 * actual, (name, actual, estimate)


@pytest.mark.parametrize(
    "shape, diameter, aspect, spacing",
    [("cylinder", 6, 4, 0.5), ("cylinder", 12, 4, 0.3), ("cylinder", 4, 0.5, 1.0), ("sphere", 8, None, 0.5)],
)
def test_marker_estimate_is_within_ten_percent_of_the_templates(shape, diameter, aspect, spacing):
    length = None if aspect is None else diameter * aspect
    p = Particles(
        shape=shape,
        diameter=diameter,
        length=length,
        gamma=1.0,
        rigid=True,
        motion="free",
        positions=np.zeros((3, 3)),
        quaternions=np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)),
    )
    template = sphere_template(diameter, spacing) if length is None else cylinder_template(diameter, length, spacing)
    assert preflight.estimated_markers(p, spacing) == pytest.approx(3 * template.count, rel=0.1)


CAVITY = """
[domain]
size = [8, 8, 3]
faces = {{ x = "wall", y = "wall", z = "periodic" }}
wall_velocity = {{ "y+" = [{lid}, 0.0, 0.0] }}
[fluid]
tau = {tau}
[output]
interval = 50
dir = "cavity"
[run]
steps = 300
"""


def test_diverging_fluid_only_run_exits_3_naming_the_step(workdir, capsys):
    path = workdir / "cavity.toml"
    path.write_text(CAVITY.format(lid=0.4, tau=0.501))
    assert main(["run", str(path), "--quiet", "--device", "cpu"]) == 3
    err = capsys.readouterr().err
    found = re.fullmatch(
        r"warpfib: the run diverged: non-finite fluid populations in (\d+) of 192 cells at step (\d+)\n", err
    )
    assert found, err
    assert int(found[1]) > 0 and int(found[2]) % 50 == 0 and int(found[2]) < 300


def test_stable_fluid_only_run_exits_0(workdir, capsys):
    path = workdir / "cavity.toml"
    path.write_text(CAVITY.format(lid=0.05, tau=0.8))
    assert main(["run", str(path), "--quiet", "--device", "cpu"]) == 0
    assert "diverged" not in capsys.readouterr().err
    assert (workdir / "cavity" / "series.h5").is_file()


@pytest.mark.parametrize("storage", ["fp32", "fp16"])
def test_divergence_check_counts_the_non_finite_cells(device, storage):
    sim = Simulation(
        Scene.from_text(CAVITY.format(lid=0.05, tau=0.8).replace("[fluid]", f'[fluid]\nstorage = "{storage}"')), device
    )
    sim.check_diverged()  # a fresh lattice is finite
    g = sim.fluid.populations.numpy().copy()
    g[3, 1, 2, 4] = np.inf
    g[0, 2, 7, 7] = np.nan
    sim.fluid.load_populations(g, 40)
    with pytest.raises(FloatingPointError, match=r"non-finite fluid populations in 2 of 192 cells at step 40"):
        sim.check_diverged()


def test_output_probe_leaves_nothing_behind(workdir):
    scene = Scene.from_text(toml({"output.dir": '"fresh/run"'}))
    preflight.preflight(scene)
    assert sorted(os.listdir(workdir)) == ["a_file", "busy"]
