#!/usr/bin/env python3
"""Does a second marker besides filtered phi explain the runs' filtered drag? (docs/seed_study.md, item 5)

    scripts/second-marker.py MARKER FILTER_SIZE_CELLS OUT.csv RUN_DIR [RUN_DIR ...]

MARKER is `slip` (each bin's mean filtered slip over the terminal velocity: a local
quantity a coarse-grid model has) or `mean-phi` (the run's domain-mean <phi>: not local,
a stand-in for whatever differs from run to run). Reads each RUN_DIR/filter/bins_<N>cells.csv
(written by `foamdem filter` or the in-run accumulation). In every bin of filtered phi that
three or more runs fill (not sparse, and a normalised drag known to better than 0.1), the
runs' normalised drags H are compared two ways, each weighted by 1/error^2:

- filtered phi alone: H is one value per bin (the weighted mean), as in a master curve;
- filtered phi and the marker: H = a + b m per bin.

Prints the rms of the runs' residuals and the chi^2 per degree of freedom of each over all
such bins; as a control, the chi^2/dof of the line when each bin's markers are shuffled
among its runs (the mean over every order but the true one: what a second parameter per
bin gains from a marker unrelated to H); and writes OUT.csv: per bin, the runs it holds, the slope b with its standard
error, and both residual rms values. A chi^2/dof near 1 says the model explains the runs'
spread within their errors.
"""
import csv
import itertools
import json
import math
import os
import sys


def run_bins(run, cells, marker):
    summary = json.load(open(os.path.join(run, "filter", "summary.json")))
    u_t = summary["terminal_velocity"]
    phi = summary["mean_volume_fraction"]
    bins = {}
    for r in csv.DictReader(open(os.path.join(run, "filter", f"bins_{cells}cells.csv"))):
        err = float(r["normalised_drag_uncertainty"])
        if r["sparse"] == "0" and 0.0 < err < 0.1:
            m = float(r["slip_mean"]) / u_t if marker == "slip" else phi
            bins[(r["phi_lo"], r["phi_hi"])] = (m, float(r["normalised_drag"]), err)
    return phi, bins


def weighted_line(points):
    """a, b, var(b) of the 1/err^2-weighted least-squares line h = a + b s."""
    w = [1.0 / e**2 for _, _, e in points]
    s0 = sum(w)
    sx = sum(wi * s for wi, (s, _, _) in zip(w, points))
    sy = sum(wi * h for wi, (_, h, _) in zip(w, points))
    sxx = sum(wi * s * s for wi, (s, _, _) in zip(w, points))
    sxy = sum(wi * s * h for wi, (s, h, _) in zip(w, points))
    det = s0 * sxx - sx * sx
    b = (s0 * sxy - sx * sy) / det
    return (sy - b * sx) / s0, b, s0 / det


def main():
    if len(sys.argv) < 6 or sys.argv[1] not in ("slip", "mean-phi"):
        sys.exit(__doc__)
    marker, cells, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    runs = [run_bins(r, cells, marker) for r in sys.argv[4:]]
    keys = sorted(set().union(*(set(b) for _, b in runs)), key=lambda k: float(k[0]))
    rows = []
    sums = {"n": 0, "ss1": 0.0, "ss2": 0.0, "chi1": 0.0, "dof1": 0, "chi2": 0.0, "dof2": 0, "chi_shuffled": 0.0}
    for key in keys:
        points = [b[key] for _, b in runs if key in b]
        if len(points) < 3:
            continue
        w = [1.0 / e**2 for _, _, e in points]
        mean = sum(wi * h for wi, (_, h, _) in zip(w, points)) / sum(w)
        a, b, var_b = weighted_line(points)
        r1 = [h - mean for _, h, _ in points]
        r2 = [h - (a + b * s) for s, h, _ in points]
        shuffled = []
        for order in itertools.permutations(range(len(points))):
            if list(order) == list(range(len(points))):
                continue
            moved = [(points[o][0], h, e) for o, (_, h, e) in zip(order, points)]
            pa, pb, _ = weighted_line(moved)
            shuffled.append(sum(((h - (pa + pb * m)) / e) ** 2 for m, h, e in moved))
        sums["chi_shuffled"] += sum(shuffled) / len(shuffled)
        sums["n"] += len(points)
        sums["ss1"] += sum(x * x for x in r1)
        sums["ss2"] += sum(x * x for x in r2)
        sums["chi1"] += sum((x / e) ** 2 for x, (_, _, e) in zip(r1, points))
        sums["chi2"] += sum((x / e) ** 2 for x, (_, _, e) in zip(r2, points))
        sums["dof1"] += len(points) - 1
        sums["dof2"] += len(points) - 2
        rows.append({
            "phi_lo": key[0],
            "phi_hi": key[1],
            "runs": len(points),
            "slope": f"{b:.4e}",
            "slope_standard_error": f"{math.sqrt(var_b):.4e}",
            "rms_residual_phi_alone": f"{math.sqrt(sum(x * x for x in r1) / len(r1)):.4e}",
            "rms_residual_phi_and_slip": f"{math.sqrt(sum(x * x for x in r2) / len(r2)):.4e}",
        })
    if not rows:
        sys.exit(f"no bin of the {cells}-cell filter is filled by three or more of the runs")
    tmp = out + ".tmp"
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, out)
    n = sums["n"]
    print(f"{len(rows)} bins of the {cells}-cell filter filled by 3 or more of {len(runs)} runs "
          f"(<phi> {', '.join(f'{p:.2f}' for p, _ in runs)}), {n} run-bins")
    print(f"filtered phi alone: rms residual {math.sqrt(sums['ss1'] / n):.4f}, "
          f"chi^2/dof {sums['chi1'] / sums['dof1']:.1f} ({sums['dof1']} dof)")
    print(f"filtered phi and {marker} (a + b m): rms residual {math.sqrt(sums['ss2'] / n):.4f}, "
          f"chi^2/dof {sums['chi2'] / sums['dof2']:.1f} ({sums['dof2']} dof)")
    print(f"control, the markers shuffled among each bin's runs: chi^2/dof {sums['chi_shuffled'] / sums['dof2']:.1f}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
