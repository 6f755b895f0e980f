#!/usr/bin/env bash
# Collect the finished runs of the seed study (scripts/seed-study.sh) into
# docs/data/seed_study/ (series, summaries, in-run filtered tables; no checkpoints) and
# print the rows of the table in docs/seed_study.md, each from `foamdem average` over
# t* >= 15 (10 blocks) and the run's own summary. A Beetstra run of <phi> X goes to phi_X,
# a run with another drag law L to L_phi_X (e.g. wen-yu_phi_0.05), a run on another grid
# to phi_X_cells_NXxNYxNZ, one in a larger box to phi_X_box_2x. summary.json is rebuilt
# from every run folder under docs/data/seed_study/, so publishing one study folder keeps
# the rows of the others.
#
#   scripts/seed-study-publish.sh [RUNS_DIR]      (default runs/seed_study)
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-runs/seed_study}
bin=${FOAMDEM_BIN:-target/release/foamdem}
[ -x "$bin" ] || bin="$runs/bin/foamdem"
data=docs/data/seed_study
entries=$(mktemp)
trap 'rm -f "$entries"' EXIT

# the drag law a run used, from its scene summary ("drag beetstra (...")
law_of() { grep -oE 'drag [a-z-]+ \(' "$1/scene-summary.txt" | head -1 | cut -d' ' -f2; }

for dir in "$runs"/phi_*; do
  [ -f "$dir/done" ] || continue
  phi=${dir##*/phi_}
  law=$(law_of "$dir")
  name=phi_$phi
  [ "$law" = beetstra ] || name=${law}_phi_$phi
  dest=$data/$name
  mkdir -p "$dest/filter" docs/img
  cp "$dir/series.csv" "$dir/scene-summary.txt" "$dest/"
  # the last run summary of the log (a run extended by a resume has one per part)
  awk '/^run summary/ { found = 1; text = "" } found { text = text $0 ORS } END { printf "%s", text }' \
    "$dir/log" > "$dest/run-summary.txt"
  cp "$dir"/filter/*.csv "$dir"/filter/*.json "$dest/filter/"
  for p in slip drag clusters; do cp "$dir/filter/$p.png" "docs/img/seed_study_${name}_$p.png"; done
done

echo "| run | <phi> | drag law | particles | slip / u_t (t* 15-35) | homogeneous slip / u_t | ratio | eps variance | wall (s) | fluid steps |"
echo "|---|---|---|---|---|---|---|---|---|---|"
for dest in "$data"/*/; do
  dest=${dest%/}
  [ -f "$dest/series.csv" ] || continue
  name=${dest##*/}
  phi=${name##*phi_}
  # the number alone: a run on another grid or box has a suffix (_cells_.., _box_2x)
  phi=${phi%%_*}
  json=$("$bin" average "$dest" --from-tstar 15 --json)
  read -r slip slip_se var var_se < <(python3 -c '
import json,sys
a=json.loads(sys.argv[1])[0]["averages"]
print(a[0]["mean"], a[0]["standard_error"], a[1]["mean"], a[1]["standard_error"])' "$json")
  summary="$dest/run-summary.txt"
  law=$(law_of "$dest")
  if [ -f "$summary" ]; then
    particles=$(grep -oE '^  [0-9]+ particles' "$summary" | grep -oE '[0-9]+')
    hom=$(grep -oE 'homogeneous-suspension value [0-9.]+' "$summary" | grep -oE '[0-9.]+$')
    wall=$(grep -oE 'in [0-9.]+ s wall' "$summary" | grep -oE '[0-9.]+')
    steps=$(grep -oE '[0-9]+ fluid steps' "$summary" | grep -oE '^[0-9]+')
  else
    # a run whose summary was lost (docs/seed_study.md says which): the particles from its
    # scene summary, the homogeneous slip from the drag law itself, the cost not known
    particles=$(grep -oE '^particles +[0-9]+' "$dest/scene-summary.txt" | grep -oE '[0-9]+$')
    hom=$("$bin" drag --law "$law" --phi "$phi" --json | python3 -c 'import json,sys; print(json.load(sys.stdin)["rows"][0]["slip_over_terminal"])')
    wall=nan
    steps="not known"
  fi
  python3 -c '
import sys
name,phi,law,n,s,se,h,v,vse,w,st=sys.argv[1:]
s,se,h,v,vse,w=map(float,(s,se,h,v,vse,w))
wall = "not known" if w != w else f"{w:.0f}"
print(f"| {name} | {phi} | {law} | {n} | {s:.4f} +- {se:.4f} | {h:.4f} | {s/h:.3f} +- {se/h:.3f} | {v:.3e} +- {vse:.1e} | {wall} | {st} |")' \
    "$name" "$phi" "$law" "$particles" "$slip" "$slip_se" "$hom" "$var" "$var_se" "$wall" "$steps"
  # one object of docs/data/seed_study/summary.json, read from the run's own summaries
  python3 - "$dest" "$phi" "$particles" "$slip" "$slip_se" "$hom" "$var" "$wall" "${THREADS:-2}" >>"$entries" <<'PY'
import json, re, sys
dest, phi, n, s, se, h, v, w, threads = sys.argv[1:]
scene = open(f"{dest}/scene-summary.txt").read()
box = re.search(r"\(([0-9.]+) x [0-9.]+ x [0-9.]+ d\)", scene).group(1)
cell = re.search(r"cells of ([0-9.]+) d", scene).group(1)
law = re.search(r"drag (\S+) ", scene).group(1)
try:
    run = open(f"{dest}/run-summary.txt").read()
    t_end = re.search(r"= ([0-9.]+) t\* in", run).group(1)
except FileNotFoundError:
    # the last t* of the series
    rows = open(f"{dest}/series.csv").read().split()
    t_end = rows[-1].split(",")[1]
print(json.dumps({
    "box_width_d": float(box), "phi": float(phi), "drag_law": law, "cell_d": float(cell),
    "particles": int(n), "tstar_from": 15.0, "tstar_to": round(float(t_end), 2),
    "slip_over_terminal": float(s), "slip_standard_error": float(se),
    "homogeneous_slip_over_terminal": float(h), "void_fraction_variance": float(v),
    # null: not known (the run's summary was lost)
    "wall_seconds": None if w == "nan" else float(w), "threads": int(threads), "run_dir": dest,
}))
PY
done
python3 -c '
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
rows.sort(key=lambda r: (r["box_width_d"], r["drag_law"], r["cell_d"], r["phi"]))
tmp = sys.argv[2] + ".tmp"
with open(tmp, "w") as f:
    json.dump(rows, f, indent=2)
    f.write("\n")
import os; os.replace(tmp, sys.argv[2])
print(f"{len(rows)} runs in {sys.argv[2]}", file=sys.stderr)' "$entries" "$data/summary.json"
# item 1's plot: the slips against <phi> beside the homogeneous slip
"$bin" plot-slips "$data/summary.json" --out docs/img/seed_study_slip_vs_phi
rm -f docs/img/seed_study_slip_vs_phi.svg
