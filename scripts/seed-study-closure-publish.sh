#!/usr/bin/env bash
# Collect the finished coarse-grid runs of scripts/seed-study-closure.sh into
# docs/data/seed_study/closure/phi_X_CLOSURE/ (series, scene and run summaries; no
# checkpoints) and, for every <phi> whose three runs are done and whose resolved run is
# published (docs/data/seed_study/phi_X), write
#   docs/data/seed_study/closure/phi_X.json   `foamdem average` of the four runs
#   docs/img/seed_study_closure_phi_X.png     their slip against t*
# and print the rows of the table in docs/seed_study.md ("The closure in use"). The
# resolved run is averaged over t* 15-35 with 10 blocks (as in the sweep's table), the
# coarse runs over t* >= FROM (default 10) with 5.
#
#   scripts/seed-study-closure-publish.sh [RUNS_DIR] [FROM]    (default runs/seed_closure, 10)
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-runs/seed_closure}
from=${2:-10}
bin=${FOAMDEM_BIN:-target/release/foamdem}
[ -x "$bin" ] || bin="$runs/bin/foamdem"
data=docs/data/seed_study
out=$data/closure
mkdir -p "$out" docs/img
closures=(microscopic published master)
label() {
  case "$1" in
    microscopic) echo "microscopic Beetstra" ;;
    published) echo "published Radl-Sundaresan" ;;
    master) echo "foamdem's master-curve fit" ;;
  esac
}
mean_se() { # JSON RUN_INDEX: "mean +- se"
  python3 -c "import json,sys; d=json.load(open('$1'))[$2]['averages'][0]; print(f\"{d['mean']:.4f} +- {d['standard_error']:.4f}\")"
}
echo "| <phi> | run | window | slip / u_t | against the resolved | wall (s) |"
echo "|---|---|---|---|---|---|"
phis=$(for d in "$runs"/phi_*_*; do [ -d "$d" ] && basename "$d" | sed -E 's/^phi_([0-9.]+)_.*/\1/'; done | sort -u)
for phi in $phis; do
  complete=1
  for c in "${closures[@]}"; do
    dir=$runs/phi_${phi}_$c
    if [ ! -f "$dir/done" ]; then
      complete=0
      continue
    fi
    dest=$out/phi_${phi}_$c
    mkdir -p "$dest"
    cp "$dir/series.csv" "$dir/scene-summary.txt" "$dest/"
    awk '/^run summary/ { found = 1; text = "" } found { text = text $0 ORS } END { printf "%s", text }' \
      "$dir/log" > "$dest/run-summary.txt"
  done
  resolved=$data/phi_$phi
  if [ $complete = 0 ] || [ ! -f "$resolved/series.csv" ]; then
    echo "| $phi | (not complete: coarse runs or the resolved run missing) | | | | |"
    continue
  fi
  json=$out/phi_$phi.json
  "$bin" average "$resolved" --from-tstar 15 --blocks 10 --columns slip_along_gravity_over_terminal --json > "$out/.resolved.json"
  "$bin" average "$out/phi_${phi}_microscopic" "$out/phi_${phi}_published" "$out/phi_${phi}_master" \
    --from-tstar "$from" --blocks 5 --columns slip_along_gravity_over_terminal --json > "$out/.coarse.json"
  python3 - "$out/.resolved.json" "$out/.coarse.json" "$json" <<'EOF'
import json, sys
resolved, coarse = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))
tmp = sys.argv[3] + ".tmp"
json.dump(resolved + coarse, open(tmp, "w"), indent=2)
import os
os.replace(tmp, sys.argv[3])
EOF
  rm -f "$out/.resolved.json" "$out/.coarse.json"
  # (--plot takes a stem: a <phi> with its dot would lose its digits to the extension)
  plot=$(mktemp -d)
  "$bin" average "$resolved" "$out/phi_${phi}_microscopic" "$out/phi_${phi}_published" "$out/phi_${phi}_master" \
    --from-tstar "$from" --blocks 5 --columns slip_along_gravity_over_terminal --plot "$plot/slip" > /dev/null
  mv "$plot/slip.png" "docs/img/seed_study_closure_phi_$phi.png"
  rm -rf "$plot"
  r=$(python3 -c "import json; d=json.load(open('$json'))[0]['averages'][0]; print(d['mean'], d['standard_error'])")
  read -r rm rse <<< "$r"
  echo "| $phi | resolved, 16 x 64 x 16 (3.33 d) | t* 15-35 | $(mean_se "$json" 0) | | $(grep -oE 'in [0-9.]+ s wall' "$resolved/run-summary.txt" | grep -oE '[0-9.]+') |"
  for k in 0 1 2; do
    c=${closures[$k]}
    line=$(python3 -c "
import json, math
d = json.load(open('$json'))[$((k + 1))]['averages'][0]
m, s = d['mean'], d['standard_error']
rel = (m / $rm - 1) * 100
err = 100 * (m / $rm) * math.hypot(s / m, $rse / $rm)
print(f\"t* {d['from_tstar']:.0f}-{d['to_tstar']:.0f} | {m:.4f} +- {s:.4f} | {rel:+.1f}% +- {err:.1f}%\")")
    wall=$(grep -oE 'in [0-9.]+ s wall' "$out/phi_${phi}_$c/run-summary.txt" | grep -oE '[0-9.]+' || echo "?")
    echo "| $phi | coarse, $(label "$c") | $line | $wall |"
  done
done
