#!/usr/bin/env python3
"""The figures policies/EXPERIMENTS.md's rules judge a calendar policy by, from the JSON of
`trainer evaluate --dates validation --region all --tariff-family all --policies DIR --json F`.

For each file: the score (the mean over the tariff families of SAC's mean per-day gap, %),
each family's pooled gap (the regions' mean SAC costs summed, less the optimum's, over the
optimum's absolute sum, %) and their mean, and SAC's and MPC's $/day above the optimum on
real tariffs and negative windows, per region.

    python3 scripts/family-scores.py m1.json m2.json
"""
import json
import sys
from collections import defaultdict

FAMILIES = ["real", "flat", "two-level", "three-level", "spike", "negative", "scaled"]


def reports(path):
    data = json.load(open(path))
    return data["reports"] if isinstance(data, dict) else data


def summarise(path):
    gaps = defaultdict(list)
    costs = defaultdict(dict)  # family -> region -> {solver: mean cost}
    for report in reports(path):
        family = report.get("tariff_family") or "real"
        by_solver = {s["solver"]: s["summary"]["mean"] for s in report["solvers"]}
        gaps[family].append(by_solver["sac"]["gap_pct"])
        costs[family][report["region"]] = {k: v["cost"] for k, v in by_solver.items()}
    families = [f for f in FAMILIES if f in gaps] + sorted(set(gaps) - set(FAMILIES))
    per_day = {f: sum(gaps[f]) / len(gaps[f]) for f in families}
    pooled = {}
    for f in families:
        sac = sum(c["sac"] for c in costs[f].values())
        optimum = sum(c["optimum"] for c in costs[f].values())
        pooled[f] = 100.0 * (sac - optimum) / abs(optimum)
    mean = lambda values: sum(values) / len(values)
    print(path)
    print(f"  score {mean(list(per_day.values())):.4f}: "
          + ", ".join(f"{f} {per_day[f]:.3f}" for f in families))
    print(f"  pooled mean {mean(list(pooled.values())):.3f}: "
          + ", ".join(f"{f} {pooled[f]:.3f}" for f in families))
    for f in ("real", "negative"):
        if f not in costs:
            continue
        regions = sorted(costs[f])
        above = {s: [costs[f][r][s] - costs[f][r]["optimum"] for r in regions] for s in ("sac", "mpc")}
        print(f"  {f} $/day above the optimum ({', '.join(regions)}): SAC "
              + ", ".join(f"{v:.1f}" for v in above["sac"])
              + f"; mean {mean(above['sac']):.1f} (MPC {mean(above['mpc']):.1f})")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for path in sys.argv[1:]:
        summarise(path)
