#!/usr/bin/env bash
# Peer benchmark for `foamdem bench coupled`: OpenFOAM v1912's DPMFoam on the comparable
# periodic box (16 x 64 x 16 cells of 3.33 d = 250 um, 48,668 parcels of 75 um at random
# non-overlapping positions written by foamdem, pairCollision with pairSpringSliderDashpot,
# Ergun/Wen-Yu drag, gravity, laminar gas, cyclic patches on all faces).
#
#   scripts/bench-dpmfoam.sh [FLUID_STEPS (5)] [RANKS (1)]
#
# Prints JSON: seconds per fluid step, collision subcycles per fluid step, and us per
# particle and collision substep (the figure docs/benchmarks.md sets beside foamdem's ns
# per particle-substep). Needs `apt-get install openfoam` (scripts/install-openfoam.sh).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
steps="${1:-5}"
ranks="${2:-1}"
foamdem="$root/target/release/foamdem"
[ -x "$foamdem" ] || (cd "$root" && cargo build --release -q)
export WM_PROJECT_DIR="${WM_PROJECT_DIR:-/usr/share/openfoam}"
case_dir="$(mktemp -d)/dpm"
mkdir -p "$case_dir"/{0,constant,system}
cd "$case_dir"
h=2.4975e-4
lx=$(awk "BEGIN{print 16*$h}"); ly=$(awk "BEGIN{print 64*$h}"); lz=$lx
dt=1.6e-4   # the fluid step: about half of foamdem's Courant-0.3 step at u_t
header() { printf 'FoamFile\n{\n    version 2.0;\n    format ascii;\n    class %s;\n    object %s;\n}\n' "$1" "$2"; }
{ header dictionary blockMeshDict; cat <<EOF
convertToMeters 1;
vertices ((0 0 0) ($lx 0 0) ($lx $ly 0) (0 $ly 0) (0 0 $lz) ($lx 0 $lz) ($lx $ly $lz) (0 $ly $lz));
blocks (hex (0 1 2 3 4 5 6 7) (16 64 16) simpleGrading (1 1 1));
boundary
(
    xmin { type cyclic; neighbourPatch xmax; faces ((0 4 7 3)); }
    xmax { type cyclic; neighbourPatch xmin; faces ((1 2 6 5)); }
    ymin { type cyclic; neighbourPatch ymax; faces ((0 1 5 4)); }
    ymax { type cyclic; neighbourPatch ymin; faces ((3 7 6 2)); }
    zmin { type cyclic; neighbourPatch zmax; faces ((0 3 2 1)); }
    zmax { type cyclic; neighbourPatch zmin; faces ((4 5 6 7)); }
);
EOF
} > system/blockMeshDict
{ header dictionary controlDict; cat <<EOF
application DPMFoam; startFrom startTime; startTime 0; stopAt endTime;
endTime $(awk "BEGIN{print ($steps + 1) * $dt}"); deltaT $dt;
writeControl timeStep; writeInterval 100000; purgeWrite 0; writeFormat binary;
writePrecision 6; writeCompression off; timeFormat general; timePrecision 6; runTimeModifiable no;
EOF
} > system/controlDict
{ header dictionary fvSchemes; cat <<'EOF'
ddtSchemes { default Euler; }
gradSchemes { default Gauss linear; }
divSchemes { default none; div(alphaPhi.air,U.air) Gauss linear; div(((alpha.air*nuEff.air)*dev2(T(grad(U.air))))) Gauss linear; }
laplacianSchemes { default Gauss linear corrected; }
interpolationSchemes { default linear; }
snGradSchemes { default corrected; }
EOF
} > system/fvSchemes
{ header dictionary fvSolution; cat <<'EOF'
solvers
{
    "(p|kinematicCloud:theta)" { solver GAMG; tolerance 1e-6; relTol 0.01; smoother GaussSeidel; }
    "(p|kinematicCloud:theta)Final" { solver GAMG; tolerance 1e-6; relTol 0; smoother GaussSeidel; }
    "(U.air)" { solver smoothSolver; smoother symGaussSeidel; tolerance 1e-5; relTol 0.1; }
    "(U.air)Final" { solver smoothSolver; smoother symGaussSeidel; tolerance 1e-5; relTol 0; }
}
PIMPLE { nOuterCorrectors 1; nCorrectors 2; momentumPredictor yes; nNonOrthogonalCorrectors 0; pRefCell 0; pRefValue 0; }
relaxationFactors {}
EOF
} > system/fvSolution
{ header dictionary decomposeParDict; echo "numberOfSubdomains $ranks; method simple; coeffs { n (1 $ranks 1); }"; } > system/decomposeParDict
{ header dictionary transportProperties; echo "continuousPhase air; rho.air 1.3; transportModel Newtonian; nu 1.3846e-05;"; } > constant/transportProperties
{ header dictionary turbulenceProperties.air; echo "simulationType laminar;"; } > constant/turbulenceProperties.air
{ header uniformDimensionedVectorField g; echo "dimensions [0 1 -2 0 0 0 0]; value (0 -9.81 0);"; } > constant/g
for f in U.air p; do
  if [ $f = p ]; then cls=volScalarField; dim="[0 2 -2 0 0 0 0]"; val="uniform 0"; else cls=volVectorField; dim="[0 1 -1 0 0 0 0]"; val="uniform (0 0 0)"; fi
  { header $cls $f; echo "dimensions $dim; internalField $val; boundaryField { \".*\" { type cyclic; } }"; } > 0/$f
done
{ header dictionary kinematicCloudProperties; cat <<'EOF'
solution
{
    active true; coupled true; transient yes; cellValueSourceCorrection off;
    interpolationSchemes { rho.air cell; U.air cellPoint; mu.air cell; }
    integrationSchemes { U Euler; }
    sourceTerms { schemes { U semiImplicit 1; } }
}
constantProperties
{
    parcelTypeId 1; rhoMin 1e-15; minParcelMass 1e-15; rho0 1500;
    youngsModulus 5e6; poissonsRatio 0.35; constantVolume false; alphaMax 0.99;
}
subModels
{
    particleForces { ErgunWenYuDrag { alphac alpha.air; } gravity; }
    injectionModels
    {
        model1
        {
            type manualInjection; massTotal 0; parcelBasisType fixed; nParticle 1; SOI 0;
            positionsFile "kinematicCloudPositions"; U0 (0 0 0);
            sizeDistribution { type fixedValue; fixedValueDistribution { value 75e-6; } }
        }
    }
    dispersionModel none;
    patchInteractionModel none;
    heatTransferModel none;
    surfaceFilmModel none;
    collisionModel pairCollision;
    pairCollisionCoeffs
    {
        maxInteractionDistance 75e-6;
        writeReferredParticleCloud no;
        pairModel pairSpringSliderDashpot;
        pairSpringSliderDashpotCoeffs
        { useEquivalentSize no; alpha 0.02; b 1.5; mu 0.10; cohesionEnergyDensity 0; collisionResolutionSteps 12; }
        wallModel wallSpringSliderDashpot;
        wallSpringSliderDashpotCoeffs
        { useEquivalentSize no; collisionResolutionSteps 12; youngsModulus 5e6; poissonsRatio 0.23; alpha 0.01; b 1.5; mu 0.09; cohesionEnergyDensity 0; }
        U U.air;
    }
    stochasticCollisionModel none;
    radiation off;
}
cloudFunctions {}
EOF
} > constant/kinematicCloudProperties
"$foamdem" bench dpmfoam-positions --particles 48668 --cells 16x64x16 --out constant/kinematicCloudPositions
blockMesh > log.blockMesh 2>&1
if [ "$ranks" -gt 1 ]; then
    decomposePar > log.decomposePar 2>&1
    mpirun --allow-run-as-root -np "$ranks" DPMFoam -parallel > log.DPMFoam 2>&1
else
    DPMFoam > log.DPMFoam 2>&1
fi
# per fluid step: its move-collide subcycles and its ExecutionTime stamp; the first step
# (injection, first neighbour search) is left out of the timing
awk -v n=48668 -v ranks="$ranks" '
    /move-collide subCycles/ { sub_[k + 1] = $1 }
    /^ExecutionTime/ { t[++k] = $3 }
    /Current number of parcels/ { parcels = $NF }
    END {
        if (k < 2) { print "{\"error\": \"DPMFoam did not step; see the log\"}"; exit 1 }
        subs = 0
        for (i = 2; i <= k; i++) subs += sub_[i]
        per = (t[k] - t[1]) / (k - 1)
        printf "{\"benchmark\": \"dpmfoam\", \"ranks\": %d, \"parcels\": %s, \"fluid_steps_timed\": %d, \"seconds_per_fluid_step\": %.3f, \"collision_subcycles_per_step\": %.1f, \"us_per_particle_substep\": %.3f}\n",
            ranks, parcels == "" ? n : parcels, k - 1, per, subs / (k - 1), (t[k] - t[1]) / (n * subs) * 1e6
    }' log.DPMFoam
echo "case and log: $case_dir" >&2
