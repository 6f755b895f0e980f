#!/usr/bin/env bash
# The decomposed DEM against the serial one on this machine, and the halo traffic per
# process (docs/parallel.md prints these tables). Needs a build with `--features mpi`
# (scripts/install-mpi.sh, then cargo build --release --features mpi).
#
#   scripts/bench-mpi.sh [FOAMDEM_BIN]
#
# The workload: a dry granular gas of the reference particles in the reference box
# (53.3 x 213.2 x 53.3 d, <phi> 0.05, 57,773 particles; scenes/granular_gas.toml with
# its contact settings), and the 107 x 427 x 107 d box (about 463,000) for the traffic.
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${1:-target/release/foamdem}"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
mpi=(mpirun --allow-run-as-root --oversubscribe)
gas() { # box width in d, duration (s), output name: the run's arguments in ARGS
    local w="$1" h
    h=$(python3 -c "print($w*4)")
    ARGS=(run scenes/granular_gas.toml --quiet --json --set "domain.size_in_diameters=[$w,$h,$w]"
        --set particles.volume_fraction=0.05 --set time.duration="$2" --set output.vtk_interval=1.0
        --set "output.directory=\"$out/$3\"")
}
ns() { python3 -c "import json,sys; d=json.load(sys.stdin); d=d.get('run', d); print(f\"{d['ns_per_particle_step']:.2f}\")"; }
# the dry run summary's traffic, per process: mean ghosts, halo bytes per step, bytes per rebuild
traffic_py="
import json,sys
d=json.load(sys.stdin); t=d['traffic']; n=len(t)
mean=lambda k: sum(x[k] for x in t)/n
halo=sum(x['halo_bytes']/max(x['halo_exchanges'],1) for x in t)/n
reb=sum(x['rebuild_bytes']/max(x['rebuilds'],1) for x in t)/n
"
echo "| configuration | ns per particle-step | speed-up over 1 process, 1 thread |"
echo "|---|---|---|"
gas 53.3 0.002 serial1
base=$("$bin" "${ARGS[@]}" --threads 1 | ns)
echo "| 1 process, 1 thread | $base | 1.00 |"
gas 53.3 0.002 serial2
t2=$("$bin" "${ARGS[@]}" --threads 2 | ns)
echo "| 1 process, 2 threads | $t2 | $(python3 -c "print(f'{$base/$t2:.2f}')") |"
gas 53.3 0.002 np2
p2=$("${mpi[@]}" -np 2 "$bin" "${ARGS[@]}" --threads 1 | ns)
echo "| 2 processes, 1 thread each | $p2 | $(python3 -c "print(f'{$base/$p2:.2f}')") |"
echo
echo "| box | processes | particles per process | ghosts per process | halo B per process and step | B per process and rebuild | rebuilds per 1000 steps |"
echo "|---|---|---|---|---|---|---|"
for w in 53.3 106.6; do
    for n in 2 4 8; do
        dur=0.0005; [ "$w" = 106.6 ] && dur=0.0002
        gas "$w" "$dur" "t${w}_$n"
        "${mpi[@]}" -np "$n" "$bin" "${ARGS[@]}" --threads 1 | python3 -c "$traffic_py
steps=d['run']['steps']
print(f\"| {$w} d | {n} | {sum(d['owned'])/n:.0f} | {mean('ghosts'):.0f} | {halo:.0f} | {reb:.0f} | {1000*t[0]['rebuilds']/steps:.1f} |\")"
    done
done

# The coupled runs' traffic: bytes each process receives per fluid step (the steps alone),
# by kind, with the native gas split over the processes (the run summary's
# `communication`); 3 fluid steps of the reference box, 1 of the 107 d box (its
# 32 x 128 x 32 cells of 3.33 d).
echo
echo "| box | cells | processes | particles B | gas halo B | gas planes B | collectives B | messages |"
echo "|---|---|---|---|---|---|---|---|"
for w in 53.3 106.6; do
    for n in 2 4 8; do
        if [ "$w" = 53.3 ]; then cells="[16, 64, 16]"; tstar=0.04; else cells="[32, 128, 32]"; tstar=0.014; fi
        h=$(python3 -c "print($w*4)")
        "${mpi[@]}" -np "$n" "$bin" run scenes/reference_box.toml --quiet --json --threads 1 \
            --set "domain.size_in_diameters=[$w,$h,$w]" --set "coupling.cells=$cells" \
            --set time.duration_tstar="$tstar" --set output.vtk_interval=1e9 \
            --set "output.directory=\"$out/c${w}_$n\"" | python3 -c "
import json,sys
d=json.load(sys.stdin); d=d.get('run',d); c=d['communication']; n=len(c)
mx=lambda k: max(x[k] for x in c)
print(f\"| {$w} d | {'x'.join(str(v) for v in d['cells'])} | {n} | {mx('particle_bytes'):.3g} | {mx('gas_halo_bytes'):.3g} | {mx('gas_plane_bytes'):.3g} | {mx('collective_bytes'):.3g} | {mx('messages'):.0f} |\")"
    done
done

# Slabs against grids of sub-boxes (domain.process_grid) for the 107 d box's dry gas: the
# ghosts per process with the shell model's count (docs/scaling.md: the particles within a
# reach r = 1.1 d of the sub-box, across its cut faces), the halo bytes per process and step.
# Oversubscribed: volumes only, not times. GRID_COUNTS overrides the process counts.
echo
echo "| processes | grid (x, y, z) | sub-box (d) | ghosts per process | shell g | halo B per process and step | B per process and rebuild |"
echo "|---|---|---|---|---|---|---|"
for n in ${GRID_COUNTS:-8 32 64}; do
    case "$n" in
        8) grids="1,8,1 2,2,2" ;;
        16) grids="1,16,1 2,4,2" ;;
        32) grids="1,32,1 2,8,2" ;;
        64) grids="1,64,1 2,16,2 4,4,4" ;;
        *) grids="1,$n,1" ;;
    esac
    for g in $grids; do
        gas 106.6 0.0001 "g${n}_${g//,/_}"
        "${mpi[@]}" -np "$n" "$bin" "${ARGS[@]}" --threads 1 --set "domain.process_grid=[$g]" | python3 -c "$traffic_py
import math
g=[int(v) for v in '$g'.split(',')]; box=[106.6,426.4,106.6]; r=1.1; density=0.05/(math.pi/6)
sub=[b/k for b,k in zip(box,g)]; ext=[a+2*r if k>1 else a for a,k in zip(sub,g)]
shell=density*(math.prod(ext)-math.prod(sub))
print(f\"| {n} | {g[0]} x {g[1]} x {g[2]} | {' x '.join(f'{a:.1f}' for a in sub)} | {mean('ghosts'):.0f} | {shell:.0f} | {halo:.0f} | {reb:.0f} |\")"
    done
done
