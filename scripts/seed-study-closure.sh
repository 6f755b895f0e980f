#!/usr/bin/env bash
# Item 6 of the seed study (docs/seed_study.md, "The closure in use"): the 53.3 d box on
# 4 x 16 x 4 cells of 13.3 d (scenes/coarse_box.toml) at each <phi> given, three ways:
# the microscopic Beetstra law, the published Radl-Sundaresan correction, and foamdem's
# master-curve fit (docs/data/seed_study/master/fitted_radl_sundaresan.json). Each run
# continues from its checkpoint when one exists and is skipped when finished, so the
# study survives interruptions; runs at low priority from a copy of the binary.
#
#   scripts/seed-study-closure.sh [RUNS_DIR] [PHI ...]    (default: runs/seed_closure, 0.05 0.15 0.30)
#
# Environment: FOAMDEM_BIN (default target/release/foamdem, copied into RUNS_DIR/bin),
# THREADS (per run, default 1), JOBS (runs at once, default 2), DURATION_TSTAR (default 30),
# DEM_STEP_FRACTION (default 0.1: t_c/10, as docs/filtered.md's coarse runs; docs/study.md
# found the slip at t_c/10 equal to the t_c/50 value at <phi> 0.05), DRAG_UPDATE_INTERVAL
# (default 10, the interval of the runs made so far, also on a resume; a later scene
# default must not change them).
# Each run writes RUNS_DIR/phi_X_CLOSURE/ (CLOSURE: microscopic, published, master) with
# series.csv and checkpoint.bin, and a file `done` when finished.
set -euo pipefail
cd "$(dirname "$0")/.."
# low priority for real (see scripts/seed-study.sh)
echo 19 > /proc/self/autogroup 2>/dev/null || true
interval=(--set "coupling.drag_update_interval=${DRAG_UPDATE_INTERVAL:-10}")
root=$(pwd)
runs=${1:-runs/seed_closure}
shift || true
phis=("$@")
if [ ${#phis[@]} -eq 0 ]; then
  phis=(0.05 0.15 0.30)
fi
mkdir -p "$runs/bin"
runs=$(cd "$runs" && pwd)
src=${FOAMDEM_BIN:-$root/target/release/foamdem}
[ -x "$src" ] || { echo "seed-study-closure: $src not built (cargo build --release)" >&2; exit 1; }
bin="$runs/bin/foamdem"
cp "$src" "$bin.new" && mv "$bin.new" "$bin"
threads=${THREADS:-1}
jobs_at_once=${JOBS:-2}
duration=${DURATION_TSTAR:-30}
step=${DEM_STEP_FRACTION:-0.1}
master="$root/docs/data/seed_study/master/fitted_radl_sundaresan.json"
[ -f "$master" ] || { echo "seed-study-closure: $master missing (foamdem filter-pool, docs/seed_study.md)" >&2; exit 1; }

one() { # PHI CLOSURE
  local phi="$1" closure="$2" dir="$runs/phi_$1_$2"
  local closure_keys=()
  case "$closure" in
    microscopic) ;;
    published) closure_keys=(--set 'fluid.filtered_correction="radl-sundaresan"') ;;
    master) closure_keys=(--set 'fluid.filtered_correction="radl-sundaresan"'
                          --set "fluid.filtered_coefficients=\"$master\"") ;;
  esac
  if [ -f "$dir/done" ]; then
    echo "seed-study-closure: $phi $closure done"
    return
  fi
  if [ -f "$dir/checkpoint.bin" ]; then
    echo "seed-study-closure: $phi $closure resumes from $dir/checkpoint.bin"
    nice -n 19 "$bin" run --threads "$threads" --resume "$dir" --quiet "${interval[@]}" >> "$dir/log" 2>&1
  else
    echo "seed-study-closure: $phi $closure starts in $dir"
    mkdir -p "$dir"
    nice -n 19 "$bin" run scenes/coarse_box.toml --threads "$threads" --quiet \
      --set "particles.volume_fraction=$phi" \
      --set "time.duration_tstar=$duration" \
      --set "time.dem_step_fraction=$step" \
      --set "output.directory=\"$dir\"" \
      --set "output.vtk_interval=1e9" \
      --set "output.checkpoint_interval=0.0118" \
      "${interval[@]}" "${closure_keys[@]}" > "$dir/log" 2>&1
  fi
  touch "$dir/done"
}

for phi in "${phis[@]}"; do
  for closure in microscopic published master; do
    while [ "$(jobs -rp | wc -l)" -ge "$jobs_at_once" ]; do
      wait -n || true
    done
    one "$phi" "$closure" &
  done
done
status=0
for job in $(jobs -p); do
  wait "$job" || status=1
done
exit $status
