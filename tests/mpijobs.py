"""Helpers of the tests of several processes: `mpiexec -n N warpfib ...` from the mpich wheel."""

import importlib.metadata
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

TIMEOUT = 120.0  # seconds a job of these tests may take at most (they take a few)


def mpiexec() -> Path:
    """The mpiexec of the installed mpich wheel (else the one on PATH); skips the test where
    mpi4py is not installed."""
    if importlib.util.find_spec("mpi4py") is None:
        pytest.skip("needs mpi4py (pip install -e '.[mpi]')")
    try:
        found = [f.locate() for f in importlib.metadata.distribution("mpich").files if f.name == "mpiexec"]
    except importlib.metadata.PackageNotFoundError:
        found = [shutil.which("mpiexec")] if shutil.which("mpiexec") else []
    assert found, "no mpiexec: install the mpi extra"
    return Path(found[0]).resolve()


def command(processes: int, *args) -> list:
    return [str(mpiexec()), "-n", str(processes), sys.executable, "-m", "warpfib.cli", *map(str, args)]


# MPICH's processes poll while they wait for each other; on the two shared cores of CI they
# would take the CPU from the process they wait for (and from the other tests): sleep instead.
QUIET_WAITING = {"MPIR_CVAR_CH4_PROGRESS_THROTTLE": "1", "MPIR_CVAR_CH4_PROGRESS_THROTTLE_NO_PROGRESS_COUNT": "64"}


# Open MPI's launcher refuses to start as root (containers, the GPU machine) unless told twice.
# Open MPI as root, on one host without ssh: its rsh launcher stops a local job where no ssh is
# installed, so it is left out (processes on this host need none)
OPEN_MPI_HERE = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1", "OMPI_MCA_plm": "^rsh"}


def environment() -> dict:
    """The test's environment without the launcher variables a job inherits under mpiexec,
    with MPICH's waiting throttled and Open MPI allowed to run as root on this host alone."""
    inherited = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "OMPI_", "MPI_LOCALNRANKS"))}
    return inherited | QUIET_WAITING | OPEN_MPI_HERE


def warpfib_mpi(processes: int, *args, timeout=TIMEOUT) -> subprocess.CompletedProcess:
    """`mpiexec -n processes warpfib ARGS`, which must succeed within `timeout` seconds."""
    done = subprocess.run(command(processes, *args), capture_output=True, text=True, timeout=timeout, env=environment())
    assert done.returncode == 0, f"exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done
