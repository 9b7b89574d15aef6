#!/usr/bin/env python3
"""Writes tests/data/pykrige_golden.json: PyKrige's local ordinary kriging answers that
tests/restore_pykrige.rs compares the CPU path with (1e-6 relative).

PyKrige: OrdinaryKriging(x, y, z, variogram_model=..., variogram_parameters=fixed dict, exact_values
default) and execute("points", qx, qy, n_closest_points=k, backend="loop").

Two data sets:
  * "scatter": 300 random points in a 60 x 40 px square (continuous coordinates: no distance ties),
    z = a fruit-like cap plus noise, 120 random queries; every model family, k = 16 and 8.
  * "pixels": a 28 x 28 px crop of a synthetic cap with a hidden vertical band; the queries are the
    hidden pixels whose k-th and (k+1)-th nearest data distances differ (so the neighbour set is
    unique: PyKrige's KD-tree and citrus-loc break ties differently, the answer must not depend on it).

Usage: python3 scripts/pykrige_golden.py [out.json]
"""
import json
import sys

import numpy as np
from pykrige.ok import OrdinaryKriging
from scipy.spatial import cKDTree

PARAMS = {
    "spherical": {"psill": 40.0, "range": 25.0, "nugget": 1.5},
    "exponential": {"psill": 30.0, "range": 30.0, "nugget": 0.8},
    "gaussian": {"psill": 60.0, "range": 20.0, "nugget": 2.0},
    "linear": {"slope": 1.7, "nugget": 0.5},
    "power": {"scale": 0.9, "exponent": 1.4, "nugget": 0.3},
}
ORDER = {
    "spherical": ["psill", "range", "nugget"],
    "exponential": ["psill", "range", "nugget"],
    "gaussian": ["psill", "range", "nugget"],
    "linear": ["slope", "nugget"],
    "power": ["scale", "exponent", "nugget"],
}


def cap(x, y, cx, cy, a, b, z0, relief):
    u = ((x - cx) / a) ** 2 + ((y - cy) / b) ** 2
    return z0 - relief * np.sqrt(np.clip(1.0 - u, 0.0, 1.0))


def krige(x, y, z, qx, qy, model, k):
    ok = OrdinaryKriging(x, y, z, variogram_model=model, variogram_parameters=PARAMS[model])
    zv, ss = ok.execute("points", qx, qy, n_closest_points=k, backend="loop")
    return np.asarray(zv, dtype=float).tolist(), np.asarray(ss, dtype=float).tolist()


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/data/pykrige_golden.json"
    rng = np.random.default_rng(20221013)
    sets = []

    x = rng.uniform(0, 60, 300)
    y = rng.uniform(0, 40, 300)
    z = cap(x, y, 30, 20, 45, 35, 850.0, 35.0) + rng.normal(0, 1.5, x.size)
    qx = rng.uniform(2, 58, 120)
    qy = rng.uniform(2, 38, 120)
    sets.append(("scatter", x, y, z, qx, qy, [(m, 16) for m in PARAMS] + [("spherical", 8)]))

    w = h = 28
    gy, gx = np.mgrid[0:h, 0:w]
    depth = cap(gx, gy, 13.5, 13.5, 20, 18, 640.0, 30.0) + rng.normal(0, 1.0, gx.shape)
    hidden = (gx >= 10) & (gx < 18)
    dx, dy, dz = gx[~hidden].astype(float), gy[~hidden].astype(float), depth[~hidden]
    hx, hy = gx[hidden].astype(float), gy[hidden].astype(float)
    tree = cKDTree(np.c_[dx, dy])
    cases_px = []
    for k in (16, 8):
        d, _ = tree.query(np.c_[hx, hy], k=k + 1)
        keep = d[:, k - 1] < d[:, k] - 1e-9
        cases_px.append((k, hx[keep], hy[keep]))
    sets_px = ("pixels", dx, dy, dz, cases_px)

    doc = {"generator": "scripts/pykrige_golden.py", "pykrige": __import__("pykrige").__version__, "sets": []}
    for name, x, y, z, qx, qy, cases in sets:
        entry = {"name": name, "x": x.tolist(), "y": y.tolist(), "z": z.tolist(), "cases": []}
        for model, k in cases:
            zv, ss = krige(x, y, z, qx, qy, model, k)
            entry["cases"].append({
                "model": model, "params": [PARAMS[model][p] for p in ORDER[model]], "k": k,
                "qx": qx.tolist(), "qy": qy.tolist(), "z": zv, "sigmasq": ss})
        doc["sets"].append(entry)
    name, x, y, z, cases_px = sets_px
    entry = {"name": name, "x": x.tolist(), "y": y.tolist(), "z": z.tolist(), "cases": []}
    for k, qx, qy in cases_px:
        for model in ("spherical", "exponential", "linear"):
            zv, ss = krige(x, y, z, qx, qy, model, k)
            entry["cases"].append({
                "model": model, "params": [PARAMS[model][p] for p in ORDER[model]], "k": k,
                "qx": qx.tolist(), "qy": qy.tolist(), "z": zv, "sigmasq": ss})
    doc["sets"].append(entry)
    with open(out, "w") as f:
        json.dump(doc, f)
    n = sum(len(c["z"]) for s in doc["sets"] for c in s["cases"])
    print(f"wrote {out}: {n} kriged points")


if __name__ == "__main__":
    main()
