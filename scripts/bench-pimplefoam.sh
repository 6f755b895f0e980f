#!/usr/bin/env bash
# The native gas solver's benchmark case in OpenFOAM v1912's pimpleFoam, side by side
# (docs/benchmarks.md): a fully periodic box of NX x NY x NZ cells of 250 um (cyclic
# patches), gas rho 1.3 kg/m^3, nu = mu/rho = 1.3846e-5 m^2/s, laminar, the same initial
# field as `foamdem bench fluid`, fixed step at Courant 0.3 of 0.1 m/s, PIMPLE 6 outer and
# 2 pressure correctors, relaxation 0.6/0.3, backward (BDF2) in time, linear (central)
# in space, GAMG for p (relTol 0.01, pFinal relTol 0, tolerance 1e-10), smoothSolver for U.
#
# usage: scripts/bench-pimplefoam.sh [NX=16] [NY=64] [NZ=16] [STEPS=20] [RANKS=1]
set -euo pipefail
nx=${1:-16}; ny=${2:-64}; nz=${3:-16}; steps=${4:-20}; ranks=${5:-1}
here=$(cd "$(dirname "$0")/.." && pwd)
command -v pimpleFoam >/dev/null || { echo "pimpleFoam not found: apt-get install openfoam" >&2; exit 1; }
export WM_PROJECT_DIR=${WM_PROJECT_DIR:-/usr/share/openfoam}
foamdem=${FOAMDEM:-$here/target/release/foamdem}
[ -x "$foamdem" ] || (cd "$here" && cargo build --release --quiet)
work=$(mktemp -d)
[ -n "${KEEP:-}" ] || trap 'rm -rf "$work"' EXIT
cd "$work"
mkdir -p system constant 0
h=250e-6
dt=$(python3 -c "print(0.3*250e-6/0.1)")
header() { printf 'FoamFile\n{\n    version 2.0;\n    format ascii;\n    class %s;\n    object %s;\n}\n' "$1" "$2"; }
{ header dictionary blockMeshDict; cat <<EOD
convertToMeters $h;
vertices ( (0 0 0) ($nx 0 0) ($nx $ny 0) (0 $ny 0) (0 0 $nz) ($nx 0 $nz) ($nx $ny $nz) (0 $ny $nz) );
blocks ( hex (0 1 2 3 4 5 6 7) ($nx $ny $nz) simpleGrading (1 1 1) );
boundary
(
    xlo { type cyclic; neighbourPatch xhi; faces ((0 4 7 3)); }
    xhi { type cyclic; neighbourPatch xlo; faces ((1 2 6 5)); }
    ylo { type cyclic; neighbourPatch yhi; faces ((0 1 5 4)); }
    yhi { type cyclic; neighbourPatch ylo; faces ((3 7 6 2)); }
    zlo { type cyclic; neighbourPatch zhi; faces ((0 3 2 1)); }
    zhi { type cyclic; neighbourPatch zlo; faces ((4 5 6 7)); }
);
EOD
} > system/blockMeshDict
{ header dictionary controlDict; cat <<EOD
application pimpleFoam; startFrom startTime; startTime 0; stopAt endTime;
endTime $(python3 -c "print($steps*$dt)"); deltaT $dt; writeControl timeStep; writeInterval 100000;
purgeWrite 0; writeFormat binary; writePrecision 12; writeCompression off; timeFormat general;
timePrecision 8; runTimeModifiable false; adjustTimeStep no;
EOD
} > system/controlDict
{ header dictionary fvSchemes; cat <<'EOD'
ddtSchemes { default backward; }
gradSchemes { default Gauss linear; }
divSchemes { default none; div(phi,U) Gauss linear; div((nuEff*dev2(T(grad(U))))) Gauss linear; }
laplacianSchemes { default Gauss linear corrected; }
interpolationSchemes { default linear; }
snGradSchemes { default corrected; }
EOD
} > system/fvSchemes
{ header dictionary fvSolution; cat <<'EOD'
solvers
{
    p { solver GAMG; smoother GaussSeidel; tolerance 1e-10; relTol 0.01; }
    pFinal { $p; relTol 0; }
    "(U|UFinal)" { solver smoothSolver; smoother symGaussSeidel; tolerance 1e-10; relTol 0; }
}
PIMPLE { nOuterCorrectors 6; nCorrectors 2; nNonOrthogonalCorrectors 0; pRefCell 0; pRefValue 0; }
relaxationFactors { fields { p 0.3; pFinal 1; } equations { U 0.6; UFinal 1; } }
EOD
} > system/fvSolution
{ header dictionary decomposeParDict; printf 'numberOfSubdomains %s;\nmethod simple;\nsimpleCoeffs { n (1 %s 1); delta 0.001; }\n' "$ranks" "$ranks"; } > system/decomposeParDict
{ header dictionary transportProperties; echo 'transportModel Newtonian; nu 1.3846153846e-5;'; } > constant/transportProperties
{ header dictionary momentumTransport; echo 'simulationType laminar;'; } > constant/momentumTransport
cp constant/momentumTransport constant/turbulenceProperties
# initial field at cell centres: u = A sin(2 pi y/Ly) cos(2 pi z/Lz), v = A sin(2 pi x/Lx)
python3 - "$nx" "$ny" "$nz" <<'PY' > 0/U
import math, sys
nx, ny, nz = map(int, sys.argv[1:])
h, A = 250e-6, 0.1
L = (nx*h, ny*h, nz*h)
print('FoamFile { version 2.0; format ascii; class volVectorField; object U; }')
print('dimensions [0 1 -1 0 0 0 0];')
print(f'internalField nonuniform List<vector> {nx*ny*nz} (')
for k in range(nz):
    for j in range(ny):
        for i in range(nx):
            x, y, z = (i+0.5)*h, (j+0.5)*h, (k+0.5)*h
            print(f'({A*math.sin(2*math.pi*y/L[1])*math.cos(2*math.pi*z/L[2]):.12e} {A*math.sin(2*math.pi*x/L[0]):.12e} 0)')
print(');')
print('boundaryField { ".*" { type cyclic; } }')
PY
printf 'FoamFile { version 2.0; format ascii; class volScalarField; object p; }\ndimensions [0 2 -2 0 0 0 0];\ninternalField uniform 0;\nboundaryField { ".*" { type cyclic; } }\n' > 0/p
blockMesh > log.blockMesh 2>&1
if [ "$ranks" -gt 1 ]; then
  decomposePar > log.decompose 2>&1
  mpirun --allow-run-as-root --oversubscribe -np "$ranks" pimpleFoam -parallel > log.pimpleFoam 2>&1
else
  pimpleFoam > log.pimpleFoam 2>&1
fi
# ExecutionTime after the first and the last step: time per step excluding start-up
first=$(grep -m1 "^ExecutionTime" log.pimpleFoam | awk '{print $3}')
last=$(grep "^ExecutionTime" log.pimpleFoam | tail -1 | awk '{print $3}')
fd=$("$foamdem" bench fluid --cells "${nx}x${ny}x${nz}" --steps "$steps" --threads "$ranks" --json)
python3 - "$first" "$last" "$steps" "$nx" "$ny" "$nz" "$ranks" "$fd" <<'PY'
import json, sys
first, last, steps, nx, ny, nz, ranks, fd = sys.argv[1:]
first, last, steps, cells = float(first), float(last), int(steps), int(nx)*int(ny)*int(nz)
fd = json.loads(fd)
pf = (last - first) / (steps - 1)
print(json.dumps({
    "cells": [int(nx), int(ny), int(nz)], "steps": steps, "cores": int(ranks),
    "pimpleFoam": {"seconds_per_step": pf, "microseconds_per_cell_step": pf * 1e6 / cells},
    "foamdem": {"seconds_per_step": fd["seconds_per_step"], "microseconds_per_cell_step": fd["microseconds_per_cell_step"],
                "mean_pressure_iterations": fd["mean_pressure_iterations"], "max_continuity_error": fd["max_continuity_error"]},
    "speedup_foamdem_over_pimplefoam": pf / fd["seconds_per_step"],
}, indent=2))
PY
