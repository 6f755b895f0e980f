#!/usr/bin/env bash
# The coarse-grid check of the filtered drag closure (docs/filtered.md, "The closure in
# use"): the resolved reference box, its filtered statistics and fit, and the same box on
# 4 x 16 x 4 cells of 13.3 d three ways (microscopic Beetstra, the published
# Radl-Sundaresan correction, foamdem's own fit), then each run's domain-averaged slip with
# block errors. All runs at DEM step t_c/10 (docs/study.md: the slip at t_c/10 equals the
# t_c/50 value within its statistical error) and the drag update interval of the published
# runs (10 substeps, whatever the scene default), checkpointed every
# 0.01 s; re-running the script resumes what a killed run left. Hours on 2 cores.
#
#   scripts/closure-in-use.sh [DURATION_TSTAR] [FIT_FROM_TSTAR] [AVERAGE_FROM_TSTAR]
#                                                               # defaults 30, 15 and 8
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
duration="${1:-30}"
fit_from="${2:-15}"
from="${3:-8}"
cargo build --release --locked -q
bin="$root/target/release/foamdem"
common=(--quiet --set time.dem_step_fraction=0.1 --set "time.duration_tstar=$duration"
    --set output.checkpoint_interval=0.01 --set coupling.drag_update_interval=10)

run() { # DIR THREADS ARGS...: resume when a checkpoint is there (a finished run resumes
         # to its summary at once); a failed run stops the script
    local dir="$1" threads="$2"
    shift 2
    if [ -f "$dir/checkpoint.bin" ]; then
        "$bin" run --resume "$dir" --quiet --threads "$threads" --set coupling.drag_update_interval=10
    else
        "$bin" run "$@" --threads "$threads"
    fi
}

run out/reference_box 2 scenes/reference_box.toml "${common[@]}" --set output.snapshot_interval=0.0118
"$bin" filter out/reference_box --from-tstar "$fit_from"
fit="$root/out/reference_box/filter/fitted_radl_sundaresan.json"
run out/coarse_box 1 scenes/coarse_box.toml "${common[@]}" &
micro=$!
run out/coarse_box_rs 1 scenes/coarse_box.toml "${common[@]}" \
    --set fluid.filtered_correction='"radl-sundaresan"' --set output.directory='"out/coarse_box_rs"' &
published=$!
wait "$micro"
wait "$published"
run out/coarse_box_fit 2 scenes/coarse_box.toml "${common[@]}" \
    --set fluid.filtered_correction='"radl-sundaresan"' --set "fluid.filtered_coefficients=\"$fit\"" \
    --set output.directory='"out/coarse_box_fit"'
"$bin" average out/reference_box out/coarse_box out/coarse_box_rs out/coarse_box_fit \
    --from-tstar "$from" --blocks 5 --columns slip_along_gravity_over_terminal --plot out/closure_in_use
