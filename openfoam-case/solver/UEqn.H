// Momentum predictor: K on the diagonal, S explicit, -eps grad p on the right
fvVectorMatrix UEqn
(
    fvm::ddt(voidfraction, U)
  + fvm::div(phi, U)
  - fvm::laplacian(voidfraction*nu, U)
  + fvm::Sp(K, U)
 ==
    voidfraction*bodyForce
  + S
);

UEqn.relax();

// With the face interpolation there is no cell-centred predictor: solved with each cell's
// own K it would hand the correctors the cell discretisation again every step (3% too much
// flow through series layers of tenfold contrast with one corrector); the PIMPLE passes
// iterate the face equation instead (pEqn.H, faceMomentumFlux in foamdemFoam.C).
if (pimple.momentumPredictor() && !faceMomentum)
{
    solve(UEqn == -voidfraction*fvc::grad(p));
}
