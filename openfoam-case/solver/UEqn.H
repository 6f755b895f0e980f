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

if (pimple.momentumPredictor() && !faceMomentum)
{
    solve(UEqn == -voidfraction*fvc::grad(p));
}
