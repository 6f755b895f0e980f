#!/usr/bin/env bash
# Two-thread speed-up of the DEM benchmark, and what this machine allows for it.
#
# Each round runs, one after the other: one thread alone; two one-thread runs at once
# (independent processes: no shared work, no barrier, so the slowdown against "alone" is
# what the machine itself loses with both cores busy: shared caches, memory bandwidth,
# the hypervisor); two threads. Interleaving keeps the three exposed to the same stretch
# of a noisy machine; minima over the rounds are the figures to compare.
#
# usage: scripts/bench-scaling.sh [PARTICLES=50653] [PHI=0.1] [ROUNDS=5] [STEPS=2000]
# prints one line per round and one JSON object with the minima, the speed-up
# (alone / two threads) and the ceiling (2 x alone / two-at-once).
set -euo pipefail
n=${1:-50653}
phi=${2:-0.1}
rounds=${3:-5}
steps=${4:-2000}
here=$(cd "$(dirname "$0")/.." && pwd)
foamdem=${FOAMDEM:-$here/target/release/foamdem}
[ -x "$foamdem" ] || (cd "$here" && cargo build --release --quiet)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

bench() { "$foamdem" bench dem --particles "$n" --phi "$phi" --steps "$steps" --threads "$1" --json; }
ns() { python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['ns_per_particle_step'])" "$1"; }

for r in $(seq "$rounds"); do
  bench 1 >"$work/alone.json"
  bench 1 >"$work/a.json" &
  bench 1 >"$work/b.json"
  wait
  bench 2 >"$work/two.json"
  echo "$r $(ns "$work/alone.json") $(ns "$work/a.json") $(ns "$work/b.json") $(ns "$work/two.json")" | tee -a "$work/rounds"
done
python3 - "$n" "$phi" "$steps" "$work/rounds" <<'PY'
import json, sys
n, phi, steps, path = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
rows = [list(map(float, l.split()[1:])) for l in open(path)]
alone = min(r[0] for r in rows)
at_once = min(max(r[1], r[2]) for r in rows)
two = min(r[3] for r in rows)
print(json.dumps({
    "particles": n, "phi": phi, "steps": steps, "rounds": len(rows),
    "ns_one_thread_alone": alone,
    "ns_one_thread_two_at_once": at_once,
    "ns_two_threads": two,
    "speed_up": round(alone / two, 3),
    "machine_ceiling": round(2 * alone / at_once, 3),
}, indent=2))
PY
