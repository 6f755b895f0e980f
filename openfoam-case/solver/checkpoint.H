/*---------------------------------------------------------------------------*\
  foamdemFoam's part of a foamdem checkpoint: every time level the next step reads,
  so that a resumed run continues bitwise (src/fluid/openfoam/mod.rs keeps it inside
  foamdem's checkpoint.bin, which is written atomically).

  Layout "checkpoint" (f64): time, time index, deltaT, stored face values F, then
      eps, eps^o, eps^oo                      (N each)
      U, U^o, U^oo                            (x, y, z per cell)
      p_dyn                                   (N)
      phi, phi^o, phi^oo                      (F each: internal faces, then each patch's)
  K and S are not in it: foamdem sends them with every step. pimpleControl keeps nothing
  from step to step (prevIter fields are stored at the start of each outer loop).

  Layout "staggered" (f64, load only): the native solver's gas state, so that a run made
  with it continues in foamdemFoam from the same state (src/fluid/openfoam/mod.rs):
      time, time index, deltaT
      eps, eps^o, eps^oo                      (N each)
      u, u^o, u^oo                            (3N each: component d of every cell's
                                               low face along d, cells x fastest)
      p_dyn in Pa                             (N)
  The face fluxes of each level are eps_f u_f . S_f with eps_f the linear interpolate of
  that level's eps (the native solver's face void fraction), and the cell velocities are
  reconstructed from them, as the face momentum interpolation does after each corrector.
\*---------------------------------------------------------------------------*/

#ifndef foamdemCheckpoint_H
#define foamdemCheckpoint_H

namespace foamdem
{

inline label storedFaces(const surfaceScalarField& f)
{
    label n = f.size();
    forAll(f.boundaryField(), patchi) n += f.boundaryField()[patchi].size();
    return n;
}

inline size_t checkpointValues(const label cells, const label faces)
{
    return 4 + 13*size_t(cells) + 3*size_t(faces);
}

inline void appendFaces(std::vector<double>& d, const surfaceScalarField& f)
{
    forAll(f, i) d.push_back(f[i]);
    forAll(f.boundaryField(), patchi)
    {
        const fvsPatchScalarField& b = f.boundaryField()[patchi];
        forAll(b, i) d.push_back(b[i]);
    }
}

inline void saveState
(
    std::vector<double>& d,
    const Time& runTime,
    const volScalarField& voidfraction,
    const volVectorField& U,
    const volScalarField& p,
    const surfaceScalarField& phi
)
{
    d.clear();
    d.reserve(checkpointValues(U.size(), storedFaces(phi)));
    d.push_back(runTime.value());
    d.push_back(runTime.timeIndex());
    d.push_back(runTime.deltaTValue());
    d.push_back(storedFaces(phi));
    for (const volScalarField* f : {&voidfraction, &voidfraction.oldTime(), &voidfraction.oldTime().oldTime()})
    {
        forAll(*f, i) d.push_back((*f)[i]);
    }
    for (const volVectorField* f : {&U, &U.oldTime(), &U.oldTime().oldTime()})
    {
        forAll(*f, i) for (direction c = 0; c < 3; ++c) d.push_back((*f)[i][c]);
    }
    forAll(p, i) d.push_back(p[i]);
    for (const surfaceScalarField* f : {&phi, &phi.oldTime(), &phi.oldTime().oldTime()})
    {
        appendFaces(d, *f);
    }
}

inline void readFaces(const std::vector<double>& d, size_t& at, surfaceScalarField& f)
{
    scalarField& in = f.primitiveFieldRef();
    forAll(in, i) in[i] = d[at++];
    forAll(f.boundaryField(), patchi)
    {
        fvsPatchScalarField& b = f.boundaryFieldRef()[patchi];
        forAll(b, i) b[i] = d[at++];
    }
}

// The saved time (d[0]), time index (d[1]) and step length (d[2]) of either load layout.
// Time::operator++ moves deltaT into deltaT0 at the next step only through the step that
// precedes it, so that step is taken again: the next step's deltaT0 is then the saved
// deltaT, as backward's coefficients need.
inline void setSavedTime(Time& runTime, const std::vector<double>& d)
{
    const scalar time = d[0], dt = d[2];
    const label index = label(d[1]);
    if (index > 0)
    {
        runTime.setTime(time - dt, index - 1);
        runTime.setDeltaT(dt);
        ++runTime;
    }
    runTime.setTime(time, index);
}

// Put the saved state back: the time and every time level.
inline void loadState
(
    const std::vector<double>& d,
    Time& runTime,
    volScalarField& voidfraction,
    volVectorField& U,
    volScalarField& p,
    surfaceScalarField& phi
)
{
    const label cells = U.size(), faces = storedFaces(phi);
    if (d.size() != checkpointValues(cells, faces) || label(d[3]) != faces)
    {
        throw std::runtime_error("checkpoint of " + std::to_string(d.size()) + " values for "
            + std::to_string(label(d[3])) + " faces, this mesh of " + std::to_string(cells) + " cells and "
            + std::to_string(faces) + " faces needs " + std::to_string(checkpointValues(cells, faces)));
    }
    setSavedTime(runTime, d);

    // take the current time index first, so that writing the levels does not shift them
    voidfraction.storeOldTimes();
    U.storeOldTimes();
    phi.storeOldTimes();
    size_t at = 4;
    for (volScalarField* f : {&voidfraction, &voidfraction.oldTime(), &voidfraction.oldTime().oldTime()})
    {
        scalarField& in = f->primitiveFieldRef();
        forAll(in, i) in[i] = d[at++];
        f->correctBoundaryConditions();
    }
    for (volVectorField* f : {&U, &U.oldTime(), &U.oldTime().oldTime()})
    {
        vectorField& in = f->primitiveFieldRef();
        forAll(in, i) for (direction c = 0; c < 3; ++c) in[i][c] = d[at++];
        f->correctBoundaryConditions();
    }
    {
        scalarField& in = p.primitiveFieldRef();
        forAll(in, i) in[i] = d[at++];
        p.correctBoundaryConditions();
    }
    for (surfaceScalarField* f : {&phi, &phi.oldTime(), &phi.oldTime().oldTime()})
    {
        readFaces(d, at, *f);
    }
}

inline size_t staggeredValues(const label cells)
{
    return 3 + 13*size_t(cells);
}

// The component of a face's area vector that carries it (a block mesh's faces are normal
// to one axis).
inline direction faceAxis(const vector& Sf)
{
    direction d = 0;
    for (direction c = 1; c < 3; ++c)
    {
        if (mag(Sf[c]) > mag(Sf[d])) d = c;
    }
    return d;
}

// One level's face fluxes from native face velocities u (3N: u[d N + c] on the low face of
// cell c along d): the face between lo and hi along d is the low face of hi.
inline void staggeredFluxes
(
    const double* u,
    const volScalarField& eps,
    surfaceScalarField& phi
)
{
    const fvMesh& mesh = phi.mesh();
    const label n = mesh.nCells();
    const surfaceScalarField epsf(fvc::interpolate(eps));
    scalarField& in = phi.primitiveFieldRef();
    forAll(in, f)
    {
        const vector& S = mesh.Sf()[f];
        const direction d = faceAxis(S);
        const label hi = S[d] > 0 ? mesh.faceNeighbour()[f] : mesh.faceOwner()[f];
        in[f] = epsf[f]*u[d*n + hi]*S[d];
    }
    forAll(mesh.boundary(), patchi)
    {
        const fvPatch& patch = mesh.boundary()[patchi];
        fvsPatchScalarField& b = phi.boundaryFieldRef()[patchi];
        if (!patch.coupled())
        {
            b = 0;    // a wall: the native solver holds its face velocity at zero
            continue;
        }
        const labelUList& inside = patch.faceCells();
        const labelUList& across = refCast<const cyclicFvPatch>(patch).neighbFvPatch().faceCells();
        forAll(b, i)
        {
            const vector& S = patch.Sf()[i];
            const direction d = faceAxis(S);
            const label hi = S[d] > 0 ? across[i] : inside[i];
            b[i] = epsf.boundaryField()[patchi][i]*u[d*n + hi]*S[d];
        }
    }
}

// Load a native solver's gas state (layout "staggered" above).
inline void loadStaggered
(
    const std::vector<double>& d,
    Time& runTime,
    volScalarField& voidfraction,
    volVectorField& U,
    volScalarField& p,
    surfaceScalarField& phi,
    const dimensionedScalar& rhoF
)
{
    const label n = U.size();
    if (d.size() != staggeredValues(n))
    {
        throw std::runtime_error("native gas state of " + std::to_string(d.size()) + " values, this mesh of "
            + std::to_string(n) + " cells needs " + std::to_string(staggeredValues(n)));
    }
    setSavedTime(runTime, d);

    voidfraction.storeOldTimes();
    U.storeOldTimes();
    phi.storeOldTimes();
    volScalarField* eps[3] = {&voidfraction, &voidfraction.oldTime(), &voidfraction.oldTime().oldTime()};
    volVectorField* vel[3] = {&U, &U.oldTime(), &U.oldTime().oldTime()};
    surfaceScalarField* flux[3] = {&phi, &phi.oldTime(), &phi.oldTime().oldTime()};
    size_t at = 3;
    for (volScalarField* f : eps)
    {
        scalarField& in = f->primitiveFieldRef();
        forAll(in, i) in[i] = d[at++];
        f->correctBoundaryConditions();
    }
    for (int level = 0; level < 3; ++level)
    {
        staggeredFluxes(d.data() + at, *eps[level], *flux[level]);
        at += 3*size_t(n);
        *vel[level] = fvc::reconstruct(*flux[level]/fvc::interpolate(*eps[level]));
        vel[level]->correctBoundaryConditions();
    }
    scalarField& in = p.primitiveFieldRef();
    forAll(in, i) in[i] = d[at++]/rhoF.value();
    p.correctBoundaryConditions();
}

} // namespace foamdem

#endif
