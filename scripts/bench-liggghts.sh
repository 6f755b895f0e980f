#!/usr/bin/env bash
# Same DEM case in LIGGGHTS 3.8 and in foamdem, side by side (see docs/benchmarks.md).
# Fully periodic cube of d = 75 um, rho_p = 1500 kg/m^3 spheres on a simple-cubic lattice,
# Gaussian velocities of rms speed 0.1 m/s, k_n = 1 N/m, k_t = 2/7 k_n, e = 0.9 (gamma_t =
# gamma_n), mu = 0.1, dt = t_c/50, Verlet skin 0.1 d (both codes), no gravity.
#
# usage: scripts/bench-liggghts.sh [N_PER_SIDE=37] [PHI=0.1] [STEPS=2000] [RANKS=1] [SKIN_D=0.1] [ROUNDS=1]
# prints one JSON object with both results and their ratio. With ROUNDS > 1 the two codes
# run alternately that many times (a noisy machine slows both alike within a round) and the
# figures are each code's fastest round; every round's ns per particle-step is listed too.
set -euo pipefail
per_side=${1:-37}
phi=${2:-0.1}
steps=${3:-2000}
ranks=${4:-1}
skin=${5:-0.1}
rounds=${6:-1}
here=$(cd "$(dirname "$0")/.." && pwd)
command -v liggghts >/dev/null || { echo "liggghts not found: apt-get install liggghts" >&2; exit 1; }
foamdem=${FOAMDEM:-$here/target/release/foamdem}
[ -x "$foamdem" ] || (cd "$here" && cargo build --release --quiet)

n=$((per_side * per_side * per_side))
read -r side a dt gamma tc <<<"$(python3 - "$per_side" "$phi" <<'PY'
import math, sys
n_side, phi = int(sys.argv[1]), float(sys.argv[2])
d, rho, k, e = 75e-6, 1500.0, 1.0, 0.9
n = n_side ** 3
side = (n * math.pi / 6 * d**3 / phi) ** (1 / 3)
m = rho * math.pi / 6 * d**3
m12 = m / 2
ln_e = math.log(e)
gamma = 2 * math.sqrt(k / m12) * (-ln_e) / math.sqrt(math.pi**2 + ln_e**2)  # 1/s, per unit m12
tc = math.pi / math.sqrt(k / m12 - gamma**2 / 4)
print(side, side / n_side, tc / 50, gamma, tc)
PY
)"
work=$(mktemp -d)
[ -n "${KEEP:-}" ] || trap 'rm -rf "$work"' EXIT
cat >"$work/in.bench" <<IN
atom_style      granular
atom_modify     map array
boundary        p p p
newton          off
communicate     single vel yes
units           si
read_data       init.data
neighbor        $(python3 -c "print($skin*75e-6)") bin
neigh_modify    delay 0
fix             m1 all property/global kn peratomtypepair 1 1.0
fix             m2 all property/global kt peratomtypepair 1 $(python3 -c "print(2/7)")
fix             m3 all property/global gamman peratomtypepair 1 ${gamma}
fix             m4 all property/global gammat peratomtypepair 1 ${gamma}
fix             m5 all property/global coefficientFriction peratomtypepair 1 0.1
pair_style      gran model hooke/stiffness tangential history
pair_coeff      * *
timestep        ${dt}
fix             integr all nve/sphere
thermo          1000
thermo_style    custom step atoms ke
run             ${steps}
IN
"$foamdem" bench dem --particles "$n" --phi "$phi" --write-liggghts-data "$work/init.data"
cd "$work"
: >rounds.txt
for r in $(seq "$rounds"); do
  if [ "$ranks" -gt 1 ]; then
    /usr/bin/time -v mpirun --allow-run-as-root --oversubscribe -np "$ranks" liggghts -in in.bench -echo none >log.txt 2>time.txt
  else
    /usr/bin/time -v liggghts -in in.bench -echo none >log.txt 2>time.txt
  fi
  atoms=$(grep -m1 -oE "[0-9]+ atoms" log.txt | grep -oE "[0-9]+")
  loop=$(grep -m1 "Loop time of" log.txt | awk '{print $4}')
  mem_mb=$(grep -m1 -oE "Memory usage per processor = [0-9.]+" log.txt | awk '{print $NF}')
  rss_kb=$(grep "Maximum resident set size" time.txt | awk '{print $NF}')
  "$foamdem" bench dem --particles "$n" --phi "$phi" --steps "$steps" --threads "$ranks" --skin "$skin" --json >fd.json
  echo "$atoms $loop $mem_mb $rss_kb $(python3 -c "import json; print(json.dumps(json.load(open('fd.json')), separators=(',', ':')))")" >>rounds.txt
done
python3 - "$steps" "$ranks" rounds.txt <<'PY'
import json, sys
steps, ranks, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
rows = []
for line in open(path):
    atoms, loop, mem_mb, rss_kb, fd = line.split(" ", 4)
    rows.append((int(atoms), float(loop), float(mem_mb), int(rss_kb), json.loads(fd)))
atoms = rows[0][0]
lg_all = [loop * 1e9 / (a * steps) for a, loop, *_ in rows]
fd_all = [r[4]["ns_per_particle_step"] for r in rows]
lg_ns, fd_ns = min(lg_all), min(fd_all)
_, loop, mem_mb, rss_kb, _ = rows[lg_all.index(lg_ns)]
fd = rows[fd_all.index(fd_ns)][4]
out = {
    "particles": atoms, "phi": fd["phi"], "steps": steps, "cores": ranks, "rounds": len(rows),
    "liggghts": {"loop_seconds": loop, "ns_per_particle_step": lg_ns,
                 "bytes_per_particle_estimate": mem_mb * 1048576 * ranks / atoms,
                 "peak_rss_bytes_per_particle": rss_kb * 1024 / atoms,
                 "ns_per_particle_step_each_round": lg_all},
    "foamdem": {"wall_seconds": fd["wall_seconds"], "ns_per_particle_step": fd_ns,
                "bytes_per_particle": fd["bytes_per_particle"],
                "peak_rss_bytes_per_particle": fd["peak_rss_bytes_per_particle"],
                "ns_per_particle_step_each_round": fd_all},
    "speedup_foamdem_over_liggghts": lg_ns / fd_ns,
}
print(json.dumps(out, indent=2))
PY
