#!/usr/bin/env python3
"""Two policies on the same days, paired: is B's difference from A larger than the days' own
spread? From two `trainer evaluate --dates ... --days-csv F` files scored on the same dates,
regions, families and seeds (each with its own `--policies`).

For each tariff family (and all of them pooled): the region-days paired, SAC's mean $/day above
the optimum under A and under B (adjusted for the end target, as the gap is), B less A, and a
95 % interval for that difference from a bootstrap that resamples whole dates (a date's
regions share its weather and, for a generated family, its tariff, so they are not independent
draws); then the same for the mean gap, in points. An interval that holds 0 says the two
policies are not told apart by these days.

What it does not see: the spread between training seeds. Two recipes' ensembles differ by
their seeds' luck as well (EXPERIMENTS.md, the seed tables); this measures the days' part only.

    python3 scripts/paired-days.py A.csv B.csv [--resamples 2000] [--seed 1]
"""
import argparse
import csv
import random
import sys
from collections import defaultdict


# `TariffFamily::ALL`'s order, as `evaluate --tariff-family all` tables them.
FAMILIES = ["real", "flat", "two-level", "three-level", "spike", "negative", "scaled"]


def day_rows(path):
    """(date, region, distribution, family, seed) -> {solver: row}."""
    days = defaultdict(dict)
    for row in csv.DictReader(open(path)):
        key = (row["date"], row["region"], row["distribution"], row["tariff_family"], row["seed"])
        days[key][row["solver"]] = row
    return days


def paired(a_path, b_path):
    """family -> list of (date, SAC above A, SAC above B, gap A, gap B); refuses days that are
    not the same days (a different optimum, or a day only one file holds)."""
    a, b = day_rows(a_path), day_rows(b_path)
    if set(a) != set(b):
        only = sorted(set(a) ^ set(b))[:3]
        sys.exit(f"{a_path} and {b_path} do not hold the same days (e.g. {only})")
    out = defaultdict(list)
    for key in sorted(a):
        ra, rb = a[key], b[key]
        if "sac" not in ra or "sac" not in rb:
            sys.exit(f"{key}: no sac row in {'A' if 'sac' not in ra else 'B'}")
        optimum = float(ra["optimum"]["adjusted_cost"])
        if abs(optimum - float(rb["optimum"]["adjusted_cost"])) > 1e-6 * max(1.0, abs(optimum)):
            sys.exit(f"{key}: the optimum differs between the files: not the same day")
        above = [float(r["sac"]["adjusted_cost"]) - optimum for r in (ra, rb)]
        gaps = [float(r["sac"]["gap_pct"]) for r in (ra, rb)]
        out[key[3]].append((key[0], above[0], above[1], gaps[0], gaps[1]))
    return out


def bootstrap(days, column, resamples, rng):
    """Mean of B less A over `days`, and a 95 % interval resampling whole dates."""
    by_date = defaultdict(list)
    for d in days:
        by_date[d[0]].append(d[column + 1] - d[column])
    dates = list(by_date)
    mean = sum(sum(v) for v in by_date.values()) / len(days)
    means = []
    for _ in range(resamples):
        picked = [by_date[rng.choice(dates)] for _ in dates]
        n = sum(len(v) for v in picked)
        means.append(sum(sum(v) for v in picked) / n)
    means.sort()
    return mean, means[int(0.025 * resamples)], means[int(0.975 * resamples) - 1]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("a")
    parser.add_argument("b")
    parser.add_argument("--resamples", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    by_family = paired(args.a, args.b)
    order = FAMILIES + sorted(set(by_family) - set(FAMILIES))
    families = {f: by_family[f] for f in order if f in by_family}
    families["all families"] = [d for days in by_family.values() for d in days]
    rng = random.Random(args.seed)
    print(f"A = {args.a}\nB = {args.b}\nB less A, 95 % interval over dates ({args.resamples} resamples)")
    print(f"{'family':<14} {'days':>5} {'A $/day':>9} {'B $/day':>9} {'B-A $/day':>10} {'interval':>18}"
          f" {'B-A gap pts':>12} {'interval':>16}")
    for family, days in families.items():
        above_a = sum(d[1] for d in days) / len(days)
        above_b = sum(d[2] for d in days) / len(days)
        dollars = bootstrap(days, 1, args.resamples, rng)
        points = bootstrap(days, 3, args.resamples, rng)
        print(f"{family:<14} {len(days):>5} {above_a:>9.1f} {above_b:>9.1f} {dollars[0]:>10.1f}"
              f" {f'[{dollars[1]:.1f}, {dollars[2]:.1f}]':>18} {points[0]:>12.3f}"
              f" {f'[{points[1]:.3f}, {points[2]:.3f}]':>16}")


if __name__ == "__main__":
    main()
