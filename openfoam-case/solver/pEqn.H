// Pressure corrector: div(eps_f^2 / A_f grad p) = div(phiHbyA) + d(eps)/dt
//
// Two momentum interpolations (PIMPLE/momentumInterpolation, docs/openfoam.md "Sub-grid
// forcing"):
//
// face (default): the face flux obeys the momentum equation written on the face
//     (faceMomentumFlux in foamdemFoam.C: K_f the two-cell mean of K, the series resistance
//     of the two half cells; the face's own old fluxes in the time derivative), and the
//     cell velocity is reconstructed from the face velocities phi/eps_f. This is the
//     staggered (MAC) discretisation of the native solver transplanted onto collocated
//     storage: a layered bed in series has u = <S>/<K> exactly.
// cell (pimpleFoam's): rAU_f = interpolate(1/A), i.e. the mean of the two cells' mobilities,
//     and the cell velocity U = HbyA - rAU eps grad p from the cell's own K. With K jumping
//     between neighbouring cells (the particle forcing of a CFD-DEM box) this lets too much
//     gas through dense cells: +161% for a tenfold contrast of alternating layers.
volScalarField rAU(1.0/UEqn.A());
surfaceScalarField epsf(fvc::interpolate(voidfraction));
volVectorField HbyA(constrainHbyA(rAU*UEqn.H(), U, p));

tmp<surfaceScalarField> trAUf;
tmp<surfaceScalarField> tphiHbyA;
if (faceMomentum)
{
    trAUf = 1.0/fvc::interpolate(UEqn.A());
    tphiHbyA = faceMomentumFlux(UEqn, trAUf(), voidfraction, K, U, phi, bdf2);
}
else
{
    trAUf = fvc::interpolate(rAU);
    tphiHbyA = epsf*fvc::flux(HbyA) + fvc::interpolate(voidfraction*rAU)*fvc::ddtCorr(voidfraction, U, phi);
}
surfaceScalarField phiHbyA("phiHbyA", tphiHbyA);
zeroWallFlux(phiHbyA);
surfaceScalarField Dp("Dp", epsf*epsf*trAUf());

while (pimple.correctNonOrthogonal())
{
    volScalarField pSource(fvc::div(phiHbyA) + (ddtVoidfraction ? 1.0 : 0.0)*fvc::ddt(voidfraction));
    if (hasWalls)
    {
        // a closed box: the source must integrate to zero for the Neumann problem to have a
        // solution; the deposit's d(eps)/dt misses that by round-off and by what the kernel
        // puts beyond a wall, so its mean is removed, as the native solver does
        pSource -= fvc::domainIntegrate(pSource)/totalVolume;
    }
    fvScalarMatrix pEqn(fvm::laplacian(Dp, p) == pSource);
    pEqn.setReference(pRefCell, pRefValue);
    SolverPerformance<scalar> perf = pEqn.solve(mesh.solver(p.select(pimple.finalInnerIter())));
    pIterations += perf.nIterations();
    ++pSolves;
    lastResidual = perf.finalResidual();

    if (pimple.finalNonOrthogonalIter())
    {
        phi = phiHbyA - pEqn.flux();
    }
}

p.relax();

if (faceMomentum)
{
    // the cell velocity is the mean of its face velocities, as on the staggered grid
    U = fvc::reconstruct(phi/epsf);
}
else
{
    U = HbyA - rAU*voidfraction*fvc::grad(p);
}
U.correctBoundaryConditions();
