#!/usr/bin/env python3
"""Batch-1 inference latency of an exported actor under onnxruntime (docs/performance.md).

    python scripts/onnx-latency.py actor.onnx [--calls 20000] [--threads 1]

Times `session.run(["action"], {"obs": x})` for one observation at a time, the way a bench host
calls it between slots, and prints the median, mean and 99th percentile in microseconds (JSON with
--json). The Rust side is `concerto bench sac --actor KIND` (its "inference ... µs").
"""

import argparse
import json
import time

import numpy as np
import onnxruntime as ort


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = a.threads
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(a.model, opts, providers=["CPUExecutionProvider"])
    dim = sess.get_inputs()[0].shape[1]
    rng = np.random.default_rng(0)
    xs = rng.uniform(-1.0, 1.0, size=(a.calls, 1, dim)).astype(np.float32)
    for x in xs[:1000]:  # warm-up
        sess.run(["action"], {"obs": x})
    times = np.empty(a.calls)
    for i, x in enumerate(xs):
        t = time.perf_counter_ns()
        sess.run(["action"], {"obs": x})
        times[i] = (time.perf_counter_ns() - t) / 1000.0
    r = {
        "model": a.model,
        "calls": a.calls,
        "onnxruntime": ort.__version__,
        "median_us": float(np.median(times)),
        "mean_us": float(times.mean()),
        "p99_us": float(np.percentile(times, 99)),
    }
    if a.json:
        print(json.dumps(r))
    else:
        print(
            f"{a.model}: onnxruntime {r['onnxruntime']} batch 1, {a.calls} calls: "
            f"median {r['median_us']:.2f} µs, mean {r['mean_us']:.2f} µs, p99 {r['p99_us']:.2f} µs"
        )


if __name__ == "__main__":
    main()
