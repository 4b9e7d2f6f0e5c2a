#!/usr/bin/env python3
"""Self time of a `perf record` of `concerto bench sac`, summed by what the code does.

Usage:
    taskset -c 0 perf record -o perf.data concerto bench sac --seconds 8 --actor mlp --json
    perf report -i perf.data --no-children --sort symbol --stdio --percent-limit 0.05 \\
        | python3 scripts/perf-categories.py [--rest N]

Prints one line per category (docs/performance.md, "On an AVX-512 core") and, with --rest N, the N
largest symbols that fell in no named category. A symbol counts in the first category whose
pattern it matches.
"""

import argparse
import re
import sys

CATEGORIES = [
    ("gemm microkernels", r"gemm_f32::microkernel"),
    ("gemm packing and driver", r"gemm_common::simd|gemm_f32::gemm|gemm_common::gemm"),
    ("libm of the host head (tanh, exp, log)", r"expm1f|tanhf|logf|expf"),
    # The 8-lane kernels of pass/vmath.rs: wide's exp / ln / tanh, inlined into closures that
    # perf names by the trait method they are called through.
    ("8-lane exp / ln / tanh (wide)", r"wide::|core::ops::function::Fn::call"),
    ("memmove / memset", r"memmove|memset"),
    ("kernel page clearing (page faults)", r"clear_page"),
    (
        "burn elementwise kernels",
        r"zip_apply|mask_fill|unary_op|lower_equal|binary_op|macerator|broadcast_binary|reduce_dim|run_vectorized",
    ),
    ("optimiser (flat Adam / Lion)", r"FlatOptimizer|optim::apply"),
    (
        "host code of the update (head, losses, stacking, replay, rng)",
        r"concerto_sac|rand|chacha|Vec<T>|concerto_policy",
    ),
    ("allocator", r"mi_|malloc|free|alloc_shim|NativeAllocation"),
]
LINE = re.compile(r"^\s*([0-9.]+)%\s+\[[^\]]*\]\s+(\S+)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rest", type=int, default=0, help="list the N largest uncategorised symbols")
    args = ap.parse_args()
    totals = {name: 0.0 for name, _ in CATEGORIES}
    other, rest, seen = 0.0, [], 0
    for line in sys.stdin:
        m = LINE.match(line)
        if not m:
            continue
        seen += 1
        pct, sym = float(m.group(1)), m.group(2)
        for name, pattern in CATEGORIES:
            if re.search(pattern, sym):
                totals[name] += pct
                break
        else:
            other += pct
            rest.append((pct, sym))
    if seen == 0:
        print("no `perf report --stdio` symbol lines on stdin", file=sys.stderr)
        return 2
    for name, _ in CATEGORIES:
        print(f"{totals[name]:6.1f} %  {name}")
    print(f"{other:6.1f} %  everything else (dispatch, layouts, shapes, thread-locals, kernel parameters)")
    print(f"{sum(totals.values()) + other:6.1f} %  listed ({seen} symbols)")
    for pct, sym in sorted(rest, reverse=True)[: args.rest]:
        print(f"    {pct:5.2f} %  {sym}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
