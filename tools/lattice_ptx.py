"""Count what the stream–collide kernels compile to, without a GPU (NVRTC, PTX for sm_90).

    python tools/lattice_ptx.py [--storage fp16] [--walls] [--arch 90] [--out ptx]

Per stream–collide kernel of the lattice module (branch and select): global loads and stores
by width, conversions, local-memory instructions (spills of per-thread arrays), branches; where
`ptxas` is on the PATH, also the registers and spill bytes of the machine code it assembles (a
PTX newer than that ptxas reads gets its version line lowered, which these kernels do not depend
on). The PTX stays in --out.
"""

import argparse
import re
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import warp as wp

from warpfib.kernels.lattice import make_lattice_kernels

COUNTED = {
    "global loads": r"ld\.global\.\S+",
    "global stores": r"st\.global\.\S+",
    "conversions f16<->f32": r"cvt\.(?:rn\.f16\.f32|f32\.f16)",
    "local memory": r"(?:ld|st)\.local\.\S+",
    "branches": r"\bbra(?:\.uni)?\b",
}


def assembled(ptx: Path, arch: int) -> dict:
    """Kernel name -> ptxas -v's register and spill line (empty without ptxas)."""
    if shutil.which("ptxas") is None:
        return {}

    def run(path):
        return subprocess.run(
            ["ptxas", f"-arch=sm_{arch}", "-v", str(path), "-o", "/dev/null"], capture_output=True, text=True
        )

    result = run(ptx)
    newest = re.search(r"current version is '([\d.]+)'", result.stderr)
    if result.returncode and newest:
        lowered = ptx.with_suffix(".lowered.ptx")
        lowered.write_text(re.sub(r"^\.version \S+", f".version {newest.group(1)}", ptx.read_text(), flags=re.M))
        result = run(lowered)
    found, name = {}, None
    for line in result.stderr.splitlines():
        entry = re.search(r"Compiling entry function '\S*?__locals__(\w+?)_[0-9a-f]{8}_cuda", line)
        if entry:
            name = entry.group(1)
        spill = re.search(r"(\d+) bytes spill stores, (\d+) bytes spill loads", line)
        if spill and name:
            found[name] = f"{spill.group(1)} B spill stores, {spill.group(2)} B spill loads"
        used = re.search(r"Used (\d+) registers", line)
        if used and name:
            found[name] = f"{used.group(1)} registers, " + found.get(name, "")
    return found


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--storage", default="fp16", choices=["fp32", "fp16"])
    parser.add_argument("--walls", action="store_true", help="walls on every face (else periodic)")
    parser.add_argument("--arch", type=int, default=90)
    parser.add_argument("--out", default="ptx")
    args = parser.parse_args()
    kernels = make_lattice_kernels(args.storage, (not args.walls,) * 3, False, False)
    paths = wp.compile_aot_module(kernels.stream_collide.module, arch=args.arch, module_dir=args.out, use_ptx=True)
    text = Path(paths[0]).read_text()
    machine = assembled(Path(paths[0]), args.arch)
    for entry in re.split(r"\.visible \.entry ", text)[1:]:
        name = re.match(r"\S*?__locals__(\w+?)_[0-9a-f]{8}_cuda", entry)
        if name is None or not name.group(1).startswith("stream_collide"):
            continue
        print(name.group(1))
        for what, pattern in COUNTED.items():
            found = Counter(re.findall(pattern, entry))
            detail = ", ".join(f"{n} {k}" for k, n in sorted(found.items())) or "none"
            print(f"  {what:22s} {sum(found.values()):4d}  ({detail})")
        if name.group(1) in machine:
            print(f"  ptxas sm_{args.arch}: {machine[name.group(1)]}")


if __name__ == "__main__":
    main()
