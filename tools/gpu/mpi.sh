#!/usr/bin/env bash
# Several processes on one CUDA GPU, from the repository root; every result file goes to $OUT.
#   mpi       what mpi4py and its MPI are here (mpi4py.get_config(), the library, CUDA-awareness)
#   pytest    the cuda:0 cases of tests/test_mpi_lattice.py and tests/test_mpi_particles.py: two
#             processes, both on cuda:0, against one process on cuda:0, bit for bit (lattice walled
#             and periodic, a settling cylinder and a contact bed across the slab face, checkpoints
#             of 2 resumed on 1 and of 1 on 2)
#   bench     tools/bench_mpi.py on 1 and 2 processes sharing cuda:0: the 251 x 251 x 240 tank
#             lattice and the 411-cylinder tank step, strong and weak, fp32, halo through host
#             memory (and device to device where the MPI is CUDA-aware). On one shared GPU the
#             ideal 2-process strong step takes as long as the 1-process step: the ratio is the
#             decomposition's overhead (halo, sums, the processes taking turns on the GPU).
# Needs mpi4py with an MPI library and that MPI's mpiexec. Where this machine has neither (no
# network to fetch them), bring the wheels: on a machine with a network,
#   pip download mpi4py==4.1.2 mpich==5.0.2 --only-binary :all: -d wheels
# and run with WHEELS=path/to/wheels: they go into a virtual environment in $TMPDIR (or /tmp)
# that sees this Python's packages.
# Expected on an H100: about 8 minutes, half of it compiling the kernels (three processes).
set -euo pipefail
: "${OUT:?set OUT to the folder for the result files}"
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
PYTHON=python
# Open MPI refuses to launch as root (as on the GPU machine) unless told twice, and its rsh
# launcher stops a one-host job where no ssh is installed
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_plm=^rsh

echo "== mpi"
if [ -n "${WHEELS:-}" ]; then
    VENV="${TMPDIR:-/tmp}/warpfib-mpi-venv"
    python -m venv --system-site-packages "$VENV"
    "$VENV/bin/pip" install -q --no-index --find-links "$WHEELS" mpi4py mpich
    PYTHON="$VENV/bin/python"
    export PATH="$VENV/bin:$PATH"
fi
"$PYTHON" - <<'PY' 2>&1 | tee "$OUT/mpi.txt"
import mpi4py
print("mpi4py", mpi4py.__version__, "config:", mpi4py.get_config() or "(none: an MPI found at run time)")
from mpi4py import MPI
from warpfib.parallel.comm import cuda_aware
print(MPI.Get_library_version().splitlines()[0], "| CUDA-aware:", cuda_aware())
PY
MPIEXEC="$(command -v mpiexec || true)"
if [ -z "$MPIEXEC" ]; then
    echo "no mpiexec on PATH: give WHEELS (see the top of this script) or put the MPI's bin on PATH" | tee -a "$OUT/mpi.txt"
    exit 2
fi
echo "mpiexec: $MPIEXEC" | tee -a "$OUT/mpi.txt"

echo "== pytest"
"$PYTHON" -m pytest -q -s -k cuda -p no:cacheprovider tests/test_mpi_lattice.py tests/test_mpi_particles.py 2>&1 \
    | tee "$OUT/pytest.txt"

echo "== bench"
"$MPIEXEC" -n 2 "$PYTHON" tools/bench_mpi.py --device cuda:0 --steps 20 --json "$OUT/bench_mpi.json" 2>&1 \
    | tee "$OUT/bench_mpi.txt"
"$PYTHON" - "$OUT/bench_mpi.json" <<'PY' | tee -a "$OUT/bench_mpi.txt"
import json, sys
records = json.load(open(sys.argv[1]))["records"]
one = {(r["case"], r["scaling"], r["transfer"]): r for r in records if r["processes"] == 1}
for r in records:
    if r["processes"] == 2 and r["scaling"] == "strong":
        base = one[r["case"], r["scaling"], r["transfer"]]
        print(f"overhead of 2 processes on one GPU, {r['case']} ({r['transfer']} halo): "
              f"{r['ms_per_step']:.3f} / {base['ms_per_step']:.3f} ms = {r['ms_per_step'] / base['ms_per_step']:.2f} x")
PY
