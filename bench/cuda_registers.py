"""Registers per thread of the CUDA rollout kernel, without a GPU: Warp compiles the kernel
ahead of time with NVRTC, and this reads the count from the cubin's EIATTR_REGCOUNT.

    python bench/cuda_registers.py [--arch 90] [--preset paper] [--json F]

At 128 threads per block an sm_90 SM holds 65,536 registers: 128 per thread allows 4 blocks
(16 warps), 138 allows 3 (12 warps). The kernel is latency-bound, so warps per SM are what a
register change costs or gains (a row-at-a-time parameter read gave 138 registers, and 9.4e9
against 1.24e10 candidate-steps/s on an H200). Rows: variant, arch, registers, warps_per_sm.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from muscleplan import sim  # noqa: E402
from muscleplan.sim import arrays, kernels  # noqa: E402

_EIATTR_REGCOUNT = 0x2F
_EIFMT_SVAL = 4


def _sections(data: bytes):
    """(name, offset, size) of each section of an ELF64 file."""
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    entsize, count, names = struct.unpack_from("<HHH", data, 0x3A)
    headers = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * entsize) for i in range(count)]
    base = headers[names][4]
    for h in headers:
        start = base + h[0]
        yield data[start : data.index(b"\0", start)].decode(), h[4], h[5]


def register_counts(cubin: Path) -> list[int]:
    """Registers of every function in a cubin (EIATTR_REGCOUNT records of ``.nv.info``)."""
    data = cubin.read_bytes()
    counts = []
    for name, offset, size in _sections(data):
        if name != ".nv.info":
            continue
        i = offset
        while i < offset + size:
            fmt, attr = data[i], data[i + 1]
            i += 2
            if fmt == _EIFMT_SVAL:
                length = struct.unpack_from("<H", data, i)[0]
                value = data[i + 2 : i + 2 + length]
                i += 2 + length
                if attr == _EIATTR_REGCOUNT:
                    counts.append(struct.unpack_from("<II", value)[1])
            else:
                i += {1: 0, 2: 1, 3: 2}.get(fmt, 0)
    return counts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arch", type=int, default=90)
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--block-dim", type=int, default=128)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    import warp as wp

    wp.config.quiet = True
    wp.init()
    model = sim.preset(args.preset)
    rows = []
    for variant, fast in (("precise", False), ("fast", True)):
        kernel = kernels.rollout_kernel(
            model.nmuscle, model.nbody, fast_math=fast, by_value=True, variant=arrays.model_variant(model)
        )
        with tempfile.TemporaryDirectory() as folder:
            wp.compile_aot_module(kernel.module, arch=args.arch, module_dir=folder, use_ptx=False)
            cubin = next(Path(folder).rglob("*.cubin"))
            registers = max(register_counts(cubin))
        allocated = -(-registers // 8) * 8  # allocation granularity
        blocks = 65536 // (allocated * args.block_dim)
        rows.append(
            {
                "variant": variant,
                "arch": args.arch,
                "registers": registers,
                "warps_per_sm": blocks * args.block_dim // 32,
            }
        )
        print(f"{variant:8s} sm_{args.arch}: {registers} registers per thread, {rows[-1]['warps_per_sm']} warps per SM")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"preset": args.preset, "block_dim": args.block_dim, "rows": rows}, indent=2) + "\n")
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
