"""Cold-cache compile time of the LBM step kernels, one lattice x collision x dtype per process.

Each variant runs in a fresh interpreter with an empty ``NUMBA_CACHE_DIR``, builds a small
solver with two wall faces (so the kernel's boundary path is exercised as in the tests) and
times its first ``step(1)``: that is the JIT compile of the step kernel and what it calls.
Prints one JSON object (seconds of wall and CPU time per variant, the host named).

    python benchmarks/compile_time/run.py [--variants D2Q9:bgk:float32,...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, sys, time, resource
import numpy as np
from mlprl.lbm import LBM
lat, model, dtype = sys.argv[1:4]
shape = (8, 32) if lat == "D2Q9" else (8, 8, 16)
s = LBM(lat, shape, tau=0.6, collision=model, dtype=np.dtype(dtype))
s.set_face("x0", "wall")
s.set_face("x1", "wall")
s.initialize()
t0, c0 = time.perf_counter(), time.process_time()
s.step(1)
print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}))
"""

DEFAULT = "D2Q9:bgk:float32,D2Q9:rbgk_smagorinsky:float32,D3Q19:bgk:float32"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default=DEFAULT,
                    help="comma-separated LATTICE:COLLISION:DTYPE (default: %(default)s)")
    args = ap.parse_args()
    from mlprl.bench.host import describe_host  # noqa: PLC0415

    out = {"host": describe_host(threads=2), "variants": {}}
    for v in args.variants.split(","):
        lat, model, dtype = v.split(":")
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            r = subprocess.run([sys.executable, "-c", CHILD, lat, model, dtype], env=env,
                               capture_output=True, text=True, check=True)
        out["variants"][v] = json.loads(r.stdout.strip().splitlines()[-1])
        print(v, out["variants"][v], file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
