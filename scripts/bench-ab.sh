#!/usr/bin/env bash
# Is binary B faster than binary A on one `foamdem bench` case, and by how much, with an
# honest error bar. On this project's shared, virtualised machine the same run varies by
# 10-30% from one minute to the next (docs/benchmarks.md), so single timings decide
# nothing; this runs the two binaries in pairs, exposed to the same stretch of noise, and
# reports the ratio B / A of each pair, their median and a 95% bootstrap interval of the
# median (resampling the pairs).
#
# usage: scripts/bench-ab.sh BIN_A BIN_B ROUNDS -- BENCH_ARGS...
#   e.g. scripts/bench-ab.sh /tmp/old/foamdem target/release/foamdem 10 -- \
#            dem --particles 50653 --phi 0.5 --steps 600 --threads 1
#
# With `--threads 1` in BENCH_ARGS the two runs of a pair run at the same time, one per
# core; otherwise one after the other. Either way the order alternates from pair to pair.
# Environment:
#   METRIC  the JSON key compared (default: ns_per_particle_step, or
#           ns_per_particle_substep when BENCH_ARGS start with `coupled`)
#   PAUSE   a pattern of processes (pkill -f) to stop for the measurement, e.g. the seed
#           study's RUNS_DIR/bin/foamdem; they are continued on any exit of this script
# Prints one line per pair and one JSON object. Running A against itself (A/A) gives the
# noise floor: the smallest difference this machine lets the given number of pairs show.
set -euo pipefail
[ $# -ge 4 ] && [ "$4" = "--" ] || { echo "usage: $0 BIN_A BIN_B ROUNDS -- BENCH_ARGS..." >&2; exit 2; }
a=$1
b=$2
rounds=$3
shift 4
for bin in "$a" "$b"; do
  [ -x "$bin" ] || { echo "bench-ab: $bin: not an executable" >&2; exit 2; }
done
[[ $rounds =~ ^[1-9][0-9]*$ ]] || { echo "bench-ab: ROUNDS=$rounds: expected a positive integer" >&2; exit 2; }
metric=${METRIC:-ns_per_particle_step}
[ -n "${METRIC:-}" ] || [ "$1" != coupled ] || metric=ns_per_particle_substep
together=0
prev=
for arg in "$@"; do
  if [ "$prev" = --threads ] && [ "$arg" = 1 ]; then together=1; fi
  prev=$arg
done
work=$(mktemp -d)
resume() {
  if [ -n "${PAUSE:-}" ]; then pkill -CONT -f "$PAUSE" || true; fi
  rm -rf "$work"
}
trap resume EXIT
if [ -n "${PAUSE:-}" ]; then pkill -STOP -f "$PAUSE" || true; fi

value() {
  python3 -c "import json,sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])" "$1" "$metric" \
    || { echo "bench-ab: no \"$metric\" in the output of $2 (METRIC=...)" >&2; exit 1; }
}

for r in $(seq "$rounds"); do
  if [ $((r % 2)) = 1 ]; then first=$a; second=$b; else first=$b; second=$a; fi
  if [ "$together" = 1 ]; then
    "$first" bench "$@" --json >"$work/first.json" &
    "$second" bench "$@" --json >"$work/second.json"
    wait $!
  else
    "$first" bench "$@" --json >"$work/first.json"
    "$second" bench "$@" --json >"$work/second.json"
  fi
  if [ "$first" = "$a" ]; then
    va=$(value "$work/first.json" "$a"); vb=$(value "$work/second.json" "$b")
  else
    va=$(value "$work/second.json" "$a"); vb=$(value "$work/first.json" "$b")
  fi
  echo "pair $r: A $va, B $vb"
  echo "$va $vb" >>"$work/pairs"
done

python3 - "$work/pairs" "$metric" "$a" "$b" "$together" <<'PY'
import json, random, statistics, sys
pairs = [tuple(map(float, line.split())) for line in open(sys.argv[1])]
ratios = [vb / va for va, vb in pairs]
rng = random.Random(1)
boot = sorted(statistics.median(rng.choices(ratios, k=len(ratios))) for _ in range(4000))
lo, hi = boot[int(0.025 * len(boot))], boot[int(0.975 * len(boot)) - 1]
print(json.dumps({
    "metric": sys.argv[2],
    "a": sys.argv[3],
    "b": sys.argv[4],
    "pairs": len(pairs),
    "at_the_same_time": sys.argv[5] == "1",
    "a_each": [p[0] for p in pairs],
    "b_each": [p[1] for p in pairs],
    "ratio_b_over_a_each": [round(x, 4) for x in ratios],
    "median_ratio_b_over_a": round(statistics.median(ratios), 4),
    "median_ratio_95_interval": [round(lo, 4), round(hi, 4)],
    "a_min": min(p[0] for p in pairs),
    "b_min": min(p[1] for p in pairs),
}, indent=2))
PY
