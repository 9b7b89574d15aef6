#!/usr/bin/env python3
"""The PyKrige peer of benches/krige.rs: local ordinary kriging of exactly the same points with the
same fixed variogram and n_closest_points=k, with the "loop" and the "C" backends; prints the
timings (median of a few runs) and the largest difference to citrus-loc's CPU estimates.

Usage: python3 scripts/bench_pykrige.py target/krige_bench/case160.json [repeats]
"""
import json
import sys
import time

import numpy as np
from pykrige.ok import OrdinaryKriging


def main():
    case = json.load(open(sys.argv[1]))
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    x, y, z = (np.asarray(case[k], dtype=float) for k in ("x", "y", "z"))
    qx, qy = np.asarray(case["qx"], dtype=float), np.asarray(case["qy"], dtype=float)
    ours = np.asarray(case["citrus_loc_z"], dtype=float)
    k = int(case["k"])
    print(f"PyKrige peer: {x.size} data points, {qx.size} targets, k = {k}, "
          f"{case['variogram_model']} {case['variogram_parameters']}")
    # On a pixel grid many targets have ties at the k-th neighbour, which PyKrige's KD-tree and
    # citrus-loc break differently; compare estimates where the neighbour set is unique.
    from scipy.spatial import cKDTree
    d, _ = cKDTree(np.c_[x, y]).query(np.c_[qx, qy], k=k + 1)
    unique = d[:, k - 1] < d[:, k] - 1e-9
    results = {}
    for backend in ("loop", "C"):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            ok = OrdinaryKriging(x, y, z, variogram_model=case["variogram_model"],
                                 variogram_parameters=case["variogram_parameters"])
            zv, _ = ok.execute("points", qx, qy, n_closest_points=k, backend=backend)
            times.append(time.perf_counter() - t0)
        zv = np.asarray(zv, dtype=float)
        diff = np.max(np.abs(zv - ours)[unique])
        diff_all = np.max(np.abs(zv - ours))
        med = float(np.median(times))
        results[backend] = med
        print(f"PyKrige backend={backend}: median {med:.3f} s over {repeats} runs "
              f"({1e6 * med / qx.size:.1f} us/target); max |PyKrige - citrus-loc| = {diff:.2e} mm on the "
              f"{unique.sum()} targets without a tie at the k-th neighbour (f32 output), "
              f"{diff_all:.2e} mm over all")
    print("PYKRIGE_SECONDS " + json.dumps(results))


if __name__ == "__main__":
    main()
