#!/usr/bin/env bash
# The seed study's runs (docs/seed_study.md): the 53.3 d reference box at several <phi>,
# each continued from its checkpoint when one exists, so the sweep survives any number of
# interruptions. Runs at low priority from a copy of the binary (so rebuilding
# target/release does not touch a running study).
#
#   scripts/seed-study.sh [RUNS_DIR] [PHI ...]     (default: runs/seed_study, the item-1 list)
#
# Environment: FOAMDEM_BIN (default target/release/foamdem, copied into RUNS_DIR/bin),
# THREADS (default 1), DURATION_TSTAR (default 35), DRAG_UPDATE_INTERVAL (default 10, the
# interval every run of the study has used, also on a resume: a later scene default must not
# change them), DRAG_LAW (default: the scene's, beetstra; e.g. wen-yu for item 3), CELLS
# (default: the scene's 16x64x16 = 3.33 d; e.g. 8x32x8 for the 6.66 d grid of item 4), BOX
# (default 1: the 53.3 x 213.2 x 53.3 d box; 2 for the 106.6 x 426.4 x 106.6 d box of item
# 2, on 32x128x32 cells of 3.33 d unless CELLS says otherwise).
# Each run writes RUNS_DIR/phi_X/ (RUNS_DIR/phi_X_cells_CELLS/ with CELLS, .._box_BOXx with
# BOX) holding
# series.csv, checkpoint.bin and the in-run filtered statistics from t* 15 under filter/,
# and a file `done` when finished. With CELLS the filters are given in diameters (10, 16.7,
# 26.7 and 53.3 d, the widths of 3, 5, 8 and 16 cells of the 3.33 d grid).
set -euo pipefail
cd "$(dirname "$0")/.."
# Low priority for real: a process started with setsid (as a background study is) has an
# autogroup of its own, and the scheduler shares the cores between autogroups before it
# looks at nice values, so `nice -n 19` alone still takes a full share from the work in
# the foreground. The autogroup's own nice value fixes that (Linux; ignored elsewhere).
echo 19 > /proc/self/autogroup 2>/dev/null || true
root=$(pwd)
runs=${1:-runs/seed_study}
shift || true
phis=("$@")
if [ ${#phis[@]} -eq 0 ]; then
  phis=(0.02 0.05 0.10 0.15 0.20 0.25 0.35 0.40)
fi
mkdir -p "$runs/bin"
src=${FOAMDEM_BIN:-$root/target/release/foamdem}
[ -x "$src" ] || { echo "seed-study: $src not built (cargo build --release)" >&2; exit 1; }
bin="$runs/bin/foamdem"
# a fresh copy only between runs, never under a running one
cp "$src" "$bin.new" && mv "$bin.new" "$bin"
threads=${THREADS:-1}
duration=${DURATION_TSTAR:-35}
extra=()
# a resume may change the interval, and would take a newer binary's default: say it always
interval=(--set "coupling.drag_update_interval=${DRAG_UPDATE_INTERVAL:-10}")
if [ -n "${DRAG_LAW:-}" ]; then
  extra+=(--set "fluid.drag_law=\"$DRAG_LAW\"")
fi
filters='["3", "5", "8", "16"]'
suffix=
if [ -n "${CELLS:-}" ]; then
  [[ $CELLS =~ ^[0-9]+x[0-9]+x[0-9]+$ ]] || { echo "seed-study: CELLS=$CELLS: expected NXxNYxNZ, e.g. 8x32x8" >&2; exit 2; }
  extra+=(--set "coupling.cells=[${CELLS//x/, }]")
  filters='["10d", "16.7d", "26.7d", "53.3d"]'
  suffix=_cells_$CELLS
fi
box=${BOX:-1}
[[ $box =~ ^[1-4]$ ]] || { echo "seed-study: BOX=$box: expected 1, 2, 3 or 4 (the box's width in 53.3 d)" >&2; exit 2; }
if [ "$box" != 1 ]; then
  extra+=(--set "domain.size_in_diameters=[$(python3 -c "b=$box; print(f'{53.3*b:.1f}, {213.2*b:.1f}, {53.3*b:.1f}')")]")
  # the same 3.33 d cells over the larger box
  [ -n "${CELLS:-}" ] || extra+=(--set "coupling.cells=[$((16 * box)), $((64 * box)), $((16 * box))]")
  suffix=${suffix}_box_${box}x
fi
for phi in "${phis[@]}"; do
  dir="$runs/phi_$phi$suffix"
  if [ -f "$dir/done" ]; then
    echo "seed-study: phi $phi done"
    continue
  fi
  if [ -f "$dir/checkpoint.bin" ]; then
    echo "seed-study: phi $phi resumes from $dir/checkpoint.bin"
    nice -n 19 "$bin" run --threads "$threads" --resume "$dir" "${interval[@]}" >> "$dir/log" 2>&1
  else
    echo "seed-study: phi $phi starts in $dir"
    mkdir -p "$dir"
    # random insertion stops at 0.35 (dem::insertion::RANDOM_INSERTION_MAX_PHI): denser
    # runs start from a simple-cubic lattice, from rest as the others
    placement=()
    if python3 -c "import sys; sys.exit(0 if float(sys.argv[1]) > 0.35 else 1)" "$phi"; then
      placement=(--set 'particles.placement="lattice"')
    fi
    nice -n 19 "$bin" run scenes/reference_box.toml --threads "$threads" \
      --set "particles.volume_fraction=$phi" \
      --set "time.duration_tstar=$duration" \
      --set "output.directory=\"$dir\"" \
      --set "output.vtk_interval=1e9" \
      --set "output.checkpoint_interval=0.0118" \
      --set "filter.from_tstar=15" \
      --set "filter.filters=$filters" \
      "${placement[@]}" "${interval[@]}" "${extra[@]}" > "$dir/log" 2>&1
  fi
  touch "$dir/done"
done
