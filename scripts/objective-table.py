#!/usr/bin/env python3
"""Summarises `g2sd diffusion check --json` files side by side (one column per file): the t = 0
and t = 128 position errors, the samples' kinematic residual and wall fraction at N = 32 and
H = 384, and the evaluation-style queries. Usage: objective-table.py NAME=CHECK.json ..."""
import json
import sys


def row(path):
    d = json.load(open(path))
    err = {(e["horizon"], e["t"]): e["position_rmse"] for e in d["denoising_error"]}
    samples = {s["horizon"]: s for s in d["samples"]}
    out = {
        "t0": [err.get((32, 0)), err.get((384, 0))],
        "t128": [err.get((384, 128))],
        "residual": [samples.get(h, {}).get("model", {}).get("kinematic_residual_mean") for h in (32, 384)],
        "wall": [samples.get(h, {}).get("model", {}).get("wall_fraction") for h in (32, 384)],
    }
    q = d.get("queries") or []
    if q:
        q = q[0] if isinstance(q, list) else q
        out["queries"] = [q["model"].get("kinematic_residual_mean"), q["model"].get("wall_fraction")]
    return out


def fmt(v):
    return "—" if v is None else f"{v:.3f}"


print("| model | t = 0 error N=32 / H=384 | t = 128 error H=384 | kinematic residual N=32 / H=384 "
      "| wall fraction N=32 / H=384 | queries: residual / wall fraction |")
print("|---|---|---|---|---|---|")
for arg in sys.argv[1:]:
    name, path = arg.split("=", 1)
    r = row(path)
    cols = [" / ".join(fmt(x) for x in r[k]) for k in ("t0", "t128", "residual", "wall")]
    cols.append(" / ".join(fmt(x) for x in r.get("queries", [None, None])))
    print(f"| {name} | " + " | ".join(cols) + " |")
