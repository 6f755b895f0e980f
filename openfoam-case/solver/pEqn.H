// Pressure corrector: div(eps_f^2 rAU_f grad p) = div(phiHbyA) + d(eps)/dt
volScalarField rAU(1.0/UEqn.A());
surfaceScalarField epsf(fvc::interpolate(voidfraction));
volVectorField HbyA(constrainHbyA(rAU*UEqn.H(), U, p));
surfaceScalarField phiHbyA
(
    "phiHbyA",
    epsf*fvc::flux(HbyA)
  + fvc::interpolate(voidfraction*rAU)*fvc::ddtCorr(voidfraction, U, phi)
);
surfaceScalarField Dp("Dp", epsf*epsf*fvc::interpolate(rAU));

while (pimple.correctNonOrthogonal())
{
    fvScalarMatrix pEqn
    (
        fvm::laplacian(Dp, p)
     == fvc::div(phiHbyA) + (ddtVoidfraction ? 1.0 : 0.0)*fvc::ddt(voidfraction)
    );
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

U = HbyA - rAU*voidfraction*fvc::grad(p);
U.correctBoundaryConditions();
