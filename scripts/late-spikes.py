#!/usr/bin/env python3
"""The late-spike sweep of policies/EXPERIMENTS.md ("Late price spikes with a binding end
target"): a spike of 13.5 $/kWh for four intervals from interval S on, laid over every
validation day's real tariff in every region (uniform noise), scored by `trainer evaluate
--dates validation --region all --set-tariff ... --days-csv`. For each start: SAC's mean $/day
above the optimum (adjusted for the end target, as the gap is), the days above 2 %, the days
where SAC's gap exceeds the price rule's, and MPC's mean gap; then the mean $/day over the
starts, the figure the SW rule judges (starts 41-44 by default).

    python3 scripts/late-spikes.py --policies DIR [--starts 41,42,43,44] [--trainer PATH]
        [--dates validation]

`--dates test` sweeps the test months instead (for the report, once a choice is made on the
validation days: never to choose).
"""
import argparse
import csv
import os
import subprocess
import sys
import tempfile

HEIGHT = 13.5
LENGTH = 4


def sweep_one(trainer, policies, start, folder, dates):
    rows_path = os.path.join(folder, f"start-{start}.csv")
    edits = []
    for t in range(start, start + LENGTH):
        edits += ["--set-tariff", f"{t}={HEIGHT}"]
    command = [trainer, "evaluate", "--dates", dates, "--region", "all",
               "--policies", policies, "--days-csv", rows_path] + edits
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return list(csv.DictReader(open(rows_path)))


def summarise(rows):
    def key(r):
        return r["date"], r["region"]

    by_solver = {}
    for r in rows:
        by_solver.setdefault(r["solver"], {})[key(r)] = r
    optimum, rule, mpc, sac = (by_solver[s] for s in ("optimum", "price-rule", "mpc", "sac"))
    above = [float(sac[k]["adjusted_cost"]) - float(optimum[k]["cost"]) for k in sac]
    gap = {k: float(r["gap_pct"]) for k, r in sac.items()}
    return {
        "days": len(sac),
        "usd_per_day": sum(above) / len(above),
        "above_2pct": sum(1 for g in gap.values() if g > 2.0),
        "worse_than_rule": sum(1 for k, g in gap.items() if g > float(rule[k]["gap_pct"])),
        "mpc_gap_pct": sum(float(r["gap_pct"]) for r in mpc.values()) / len(mpc),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policies", required=True)
    parser.add_argument("--starts", default="41,42,43,44")
    parser.add_argument("--trainer", default="target/release/trainer")
    parser.add_argument("--dates", default="validation")
    args = parser.parse_args()
    starts = [int(s) for s in args.starts.split(",")]
    figures = []
    with tempfile.TemporaryDirectory() as folder:
        for start in starts:
            s = summarise(sweep_one(args.trainer, args.policies, start, folder, args.dates))
            figures.append(s["usd_per_day"])
            print(f"start {start}: {s['usd_per_day']:.1f} $/day above the optimum, "
                  f"{s['above_2pct']} of {s['days']} days above 2 %, "
                  f"{s['worse_than_rule']} worse than the price rule; "
                  f"MPC {s['mpc_gap_pct']:.3f} %")
    print(f"{args.policies}: mean over starts {args.starts}: "
          f"{sum(figures) / len(figures):.1f} $/day")


if __name__ == "__main__":
    sys.exit(main())
