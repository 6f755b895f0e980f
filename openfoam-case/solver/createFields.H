Info<< "Reading transportProperties" << endl;
IOdictionary transportProperties
(
    IOobject("transportProperties", runTime.constant(), mesh, IOobject::MUST_READ_IF_MODIFIED, IOobject::NO_WRITE)
);
// kinematic viscosity mu_f/rho_f, gas density, mixture density and an imposed mean gradient
const dimensionedScalar nu("nu", dimViscosity, transportProperties);
const dimensionedScalar rhoF("rhoF", dimDensity, transportProperties);
const dimensionedScalar rhoMix("rhoMix", dimDensity, transportProperties);
const dimensionedVector meanPressureGradient
(
    "meanPressureGradient",
    dimPressure/dimLength,
    transportProperties.lookupOrDefault<vector>("meanPressureGradient", Zero)
);
const dimensionedVector g("g", dimAcceleration, transportProperties);

volVectorField U
(
    IOobject("U", runTime.timeName(), mesh, IOobject::MUST_READ, IOobject::AUTO_WRITE),
    mesh
);
volScalarField p
(
    IOobject("p", runTime.timeName(), mesh, IOobject::MUST_READ, IOobject::AUTO_WRITE),
    mesh
);
volScalarField voidfraction
(
    IOobject("voidfraction", runTime.timeName(), mesh, IOobject::MUST_READ, IOobject::AUTO_WRITE),
    mesh
);
voidfraction.oldTime().oldTime();
volScalarField K
(
    IOobject("K", runTime.timeName(), mesh, IOobject::NO_READ, IOobject::AUTO_WRITE),
    mesh,
    dimensionedScalar("K", dimless/dimTime, 0)
);
volVectorField S
(
    IOobject("S", runTime.timeName(), mesh, IOobject::NO_READ, IOobject::AUTO_WRITE),
    mesh,
    dimensionedVector("S", dimAcceleration, Zero)
);
U.oldTime().oldTime();

// eps-weighted volumetric flux eps U . Sf
surfaceScalarField phi
(
    IOobject("phi", runTime.timeName(), mesh, IOobject::NO_READ, IOobject::NO_WRITE),
    fvc::interpolate(voidfraction)*fvc::flux(U)
);
// both old levels stored from the first step, as for U: the face ddtCorr of BDF2 needs
// phi^oo at the second step (created on first use it would be a copy of phi^o)
phi.oldTime().oldTime();

label pRefCell = 0;
scalar pRefValue = 0.0;
setRefCell(p, pimple.dict(), pRefCell, pRefValue);
mesh.setFluxRequired(p.name());

const bool ddtVoidfraction = pimple.dict().lookupOrDefault<Switch>("ddtVoidfraction", true);
// the body force per unit gas mass of the mixture-weight split
const dimensionedVector bodyForce((1.0 - rhoMix/rhoF)*g - meanPressureGradient/rhoF);

// PIMPLE/momentumInterpolation: face (the staggered grid's face momentum, default) or cell
// (pimpleFoam's Rhie-Chow with interpolate(1/A)); pEqn.H says why
const word momentumInterpolation(pimple.dict().getOrDefault<word>("momentumInterpolation", "face"));
if (momentumInterpolation != "face" && momentumInterpolation != "cell")
{
    FatalIOErrorInFunction(pimple.dict())
        << "PIMPLE/momentumInterpolation " << momentumInterpolation << ": expected face or cell" << exit(FatalIOError);
}
const bool faceMomentum = momentumInterpolation == "face";
// the exact face ddtCorr follows the time scheme of ddt(voidfraction,U)
const bool bdf2 = mesh.ddtScheme("default")[0].wordToken() == "backward";
Info<< "foamdemFoam: momentum interpolation " << momentumInterpolation << ", time scheme "
    << (bdf2 ? "backward" : "Euler") << endl;

// walls (no-slip patches on the non-periodic axes, case.rs): the closed box's pressure
// source loses its mean (pEqn.H)
bool hasWalls = false;
forAll(mesh.boundary(), patchi)
{
    hasWalls = hasWalls || isA<wallFvPatch>(mesh.boundary()[patchi]);
}
// every processor must take the same branch (the mean removal is a global sum)
reduce(hasWalls, orOp<bool>());
const dimensionedScalar totalVolume("V", dimVolume, gSum(mesh.V()));
