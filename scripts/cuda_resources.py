#!/usr/bin/env python3
"""Compile every kernel module for a CUDA architecture without a GPU, and report registers per kernel.

Warp ships NVRTC, so its CUDA code generation can be compiled on a machine with no GPU or driver: this builds each
module of solver_side.kernels in both precisions, at the block sizes the planner launches it with, to PTX for
``--arch`` (default 90, the H100). Where ``ptxas`` is on the PATH it then assembles each PTX with ``-v`` and prints
the registers, shared memory and stack of every forward kernel (a CUDA block has 64 Ki registers: registers x
block size must stay below that). Exit status 1 if any module fails to compile.

    python scripts/cuda_resources.py                 # every module, both precisions
    python scripts/cuda_resources.py --modules rollout update --precision float32
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# block sizes each module's kernels are launched with (solver_side/buffers.py, config defaults)
BLOCKS = {"horizon": [256], "sampling": [256], "self_collision": [256], "collision": [256], "informed": [256],
          "rollout": [64, 256], "collision_stage": [32],  # buffers.COLLISION_LANES
          "update": [128]}
ENTRY = re.compile(r"Compiling entry function '(\w+?)_[0-9a-f]+_cuda_kernel_forward'")
USED = re.compile(r"Used (\d+) registers(.*)")


def ptxas_report(ptx: Path, arch: int, ptxas: str) -> list[str]:
    """One line per forward kernel: name, registers, and what else ptxas says it uses."""
    text = ptx.read_text()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "module.ptx"
        cmd = [ptxas, f"-arch=sm_{arch}", "-v", str(src), "-o", str(Path(tmp) / "module.cubin")]
        src.write_text(text)
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        # NVRTC may write a newer PTX ISA version than this ptxas reads: retry at the version it names
        if m := re.search(r"Unsupported \.version \S+; current version is '([\d.]+)'", out.stdout + out.stderr):
            src.write_text(re.sub(r"^\.version [\d.]+", f".version {m.group(1)}", text, count=1, flags=re.M))
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    lines, name = [], None
    for line in (out.stdout + out.stderr).splitlines():
        if m := ENTRY.search(line):
            name = m.group(1)
        elif (m := USED.search(line)) and name:
            lines.append(f"{name:<36} {m.group(1):>4} registers{m.group(2)}")
            name = None
    if out.returncode != 0:
        lines.append("ptxas failed: " + (out.stderr.strip().splitlines() or ["?"])[-1])
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability, e.g. 90 (H100), 86, 75")
    p.add_argument("--precision", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    p.add_argument("--modules", nargs="+", default=list(BLOCKS), choices=list(BLOCKS))
    args = p.parse_args(argv)

    import warp as wp

    import solver_side  # noqa: F401  (quiet warp)
    from solver_side.kernels import kernel_set

    wp.init()
    ptxas = shutil.which("ptxas")
    ok = True
    with tempfile.TemporaryDirectory() as out:
        for precision in args.precision:
            ks = kernel_set(precision)
            for name in args.modules:
                module = getattr(ks, name)
                for block in BLOCKS[name]:
                    wp.get_module(module.__name__).options["block_dim"] = block
                    try:
                        paths = wp.compile_aot_module(module, arch=args.arch, use_ptx=True,
                                                      module_dir=Path(out) / f"{precision}_{name}_{block}")
                    except Exception as e:
                        ok = False
                        print(f"{precision} {name} block {block}: compile FAILED: {e}")
                        continue
                    print(f"{precision} {name} block {block}: compiled for sm_{args.arch}")
                    if ptxas:
                        for line in ptxas_report(Path(paths[0]), args.arch, ptxas):
                            print("    " + line)
    if not ptxas:
        print("(no ptxas on the PATH: registers not reported)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
