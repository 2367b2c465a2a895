"""Follow an exported field without ncds-drake: torch's AOTInductor runtime and numpy only.

    ncds-drake export models/skills/angle.skill --out angle.pt2
    python examples/exported_field.py angle.pt2 [--steps 2000]

It checks the package's metadata, integrates ẋ = f(x) by RK4 from the first demonstration's
start at the demonstrations' sampling interval (both stored in the file), stops at the first
non-finite velocity, and times single queries. ``examples/exported_field.cpp`` does the same
from C++.
"""

import argparse
import json
import sys
import time

import numpy as np
import torch
import torch._inductor

FORMAT, VERSION = "ncds-drake-field", "1"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("package", help="a .pt2 file written by `ncds-drake export`")
    p.add_argument("--steps", type=int, default=2000, help="RK4 steps (default %(default)s)")
    a = p.parse_args()
    torch.set_num_threads(1)
    try:
        loader = torch._inductor.aoti_load_package(a.package, run_single_threaded=True).loader
    except Exception as exc:  # noqa: BLE001 - any unreadable package is the same user error
        sys.exit(f"exported_field: error: {a.package}: not a loadable AOTInductor package ({type(exc).__name__})")
    meta = loader.get_metadata()
    if meta.get("format") != FORMAT or meta.get("format_version") != VERSION:
        sys.exit(f"exported_field: error: {a.package}: not an ncds-drake exported field of format version {VERSION}")
    dt, x, target = float(meta["dt"]), np.array(json.loads(meta["start"])), np.array(json.loads(meta["target"]))

    def field(state: np.ndarray) -> np.ndarray:
        return loader.run([torch.from_numpy(state[None])])[0].numpy()[0]

    for i in range(a.steps):
        k1 = field(x)
        k2 = field(x + 0.5 * dt * k1)
        k3 = field(x + 0.5 * dt * k2)
        k4 = field(x + dt * k3)
        step = dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if not np.all(np.isfinite(step)):
            sys.exit(f"exported_field: error: the field returned a non-finite velocity at step {i}; stopped")
        x = x + step
    started = time.perf_counter()
    for _ in range(1000):
        field(x)
    us = (time.perf_counter() - started) * 1e3
    print(f"{meta['kind']} skill ({meta['model']}, D={meta['dim']}, {meta['units']}): {a.steps} RK4 steps of {dt:g} s "
          f"from the first demonstration's start end at {json.dumps(x.tolist())}, {np.linalg.norm(x - target):.3g} "
          f"{meta['units']} from the target; one query {us:.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
