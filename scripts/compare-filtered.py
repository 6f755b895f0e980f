#!/usr/bin/env python3
"""Side-by-side filtered statistics of several runs (docs/seed_study.md, the drag-law item).

    scripts/compare-filtered.py FILTER_SIZE_CELLS RUN_DIR [RUN_DIR ...]

Reads RUN_DIR/filter/bins_<N>cells.csv and summary.json (written by `foamdem filter` or
by the in-run accumulation) and prints a markdown table: per volume-fraction bin with
enough samples in every run, the filtered slip over each run's terminal velocity and the
normalised filtered drag (filtered drag over the run's microscopic law at the filtered
state), each with its time-block uncertainty.
"""
import csv
import json
import os
import sys


def table(run, cells):
    summary = json.load(open(os.path.join(run, "filter", "summary.json")))
    rows = list(csv.DictReader(open(os.path.join(run, "filter", f"bins_{cells}cells.csv"))))
    width = next(f["width_diameters"] for f in summary["filters"] if round(f["width_cells"]) == cells)
    return summary, width, {(r["phi_lo"], r["phi_hi"]): r for r in rows if r["sparse"] == "0"}


def main():
    cells = int(sys.argv[1])
    runs = sys.argv[2:]
    tables = [table(r, cells) for r in runs]
    keys = sorted(set.intersection(*(set(t[2]) for t in tables)), key=lambda k: float(k[0]))
    width = tables[0][1]
    head = "| filtered phi |" + "".join(
        f" slip / u_t, {s['law']} | normalised drag, {s['law']} |" for s, _, _ in tables)
    print(f"Filter {cells} cells = {width:.1f} d; bins with at least the minimum samples in every run")
    print()
    print(head)
    print("|---|" + "---|---|" * len(tables))
    for k in keys:
        line = f"| {k[0]}-{k[1]} |"
        for s, _, rows in tables:
            r = rows[k]
            u_t = s["terminal_velocity"]
            line += (f" {float(r['slip_mean']) / u_t:.3f} +- {float(r['slip_uncertainty']) / u_t:.3f} |"
                     f" {float(r['normalised_drag']):.3f} +- {float(r['normalised_drag_uncertainty']):.3f} |")
        print(line)


if __name__ == "__main__":
    main()
