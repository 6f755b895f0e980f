/*---------------------------------------------------------------------------*\
Application
    foamdemFoam

Description
    The gas phase of foamdem's CFD-DEM co-simulation: the volume-averaged
    incompressible equations ("model A", docs/physics.md section 4),
    derived from pimpleFoam's structure, driven step by step by foamdem
    through its exchange (exchange.H):

        d(eps)/dt + div(eps U) = 0
        d(eps U)/dt + div(eps U U) - div(eps nu grad U) + K U
            = -eps grad p + eps (1 - rhoMix/rhoF) g - eps G/rhoF + S

    in kinematic form (p, K and S divided by rhoF). K is implicit (on the matrix
    diagonal), S explicit, both received each step with eps; the pressure is the
    dynamic part p_dyn of p = p_dyn + rhoMix g.x (+ G.x) of a periodic box.
    The pressure equation carries eps^2/(a_P + K) and d(eps)/dt (switchable by
    PIMPLE/ddtVoidfraction). Returns cell-centred U, the total pressure gradient
    grad p_dyn + rhoMix g + G (Pa/m) and p_dyn (Pa).

Usage
    foamdemFoam -case DIR -transport file|shm -exchange PATH [-timeout S] [-parent PID]
    mpirun -np M foamdemFoam -parallel ... -parent PID   (exchange PATH/processorN)
\*---------------------------------------------------------------------------*/

#include "fvCFD.H"
#include "pimpleControl.H"
#include "wallFvPatch.H"
#include "cyclicFvPatch.H"
#include "exchange.H"
#include "checkpoint.H"
#include <memory>

// The coefficients of the time derivative of this step, as backwardDdtScheme takes them:
// d(eps U)/dt = (c eps U - c0 eps^o U^o + c00 eps^oo U^oo)/dt, Euler (c = c0 = 1, c00 = 0)
// with bdf2 off and on the first step.
struct TimeCoefficients
{
    bool second;
    scalar c, c0, c00;

    TimeCoefficients(const Time& runTime, const bool bdf2)
    {
        const scalar dt = runTime.deltaTValue();
        second = bdf2 && runTime.timeIndex() >= 2;
        const scalar dt0 = second ? runTime.deltaT0Value() : GREAT;
        c = 1 + dt/(dt + dt0);
        c00 = second ? dt*dt/(dt0*(dt + dt0)) : 0.0;
        c0 = c + c00;
    }
};

// The eps-weighted face flux of the face momentum equation without its pressure part, one
// iteration of it from the cell velocities U and the face fluxes phi of the last corrector.
//
// The face equation is written about u_ref = interpolate(eps U)/eps_f:
//     A_f u_f = (A_f - K_f) u_ref + (H - A U + K U)_f + ddtFaceCorr + a_f (u_f^last - u_ref)
//               - eps_f grad_f p
// - (H - A U + K U)_f, the interpolated cell residual without the pressure and without the
//   drag: K acts on the face velocity alone, as the two-cell mean K_f u_f (interpolating
//   K U instead would add (K_P - K_N)(U_P - U_N)/4 per face, an O(1) change of the drag
//   where K and U jump between neighbouring cells, 10% in a clustered bed);
// - ddtFaceCorr: interpolate(H - A U) carries the old-time term rDeltaT (c0 eps^o U^o -
//   c00 eps^oo U^oo) from the cells; it is replaced by the faces' own old fluxes
//   rDeltaT (c0 phi^o - c00 phi^oo) (an exact ddtCorr, coupling coefficient 1);
// - a_f = A_f - (c eps/dt + K)_f, the convection-diffusion (and relaxation) diagonal: its
//   neighbour half in (H - A U)_f acts on the cell velocities, so it must act on the same
//   velocities here, which the last iterate u_f^last does at convergence; with a_f on u_f
//   instead, the fixed point would change the viscous term at O(1) (a smooth flow then
//   differs from the staggered solution by 1%, not falling with h).
// At convergence K_f u_f = S_f - eps_f grad_f p + (viscous, convective terms) on every
// face, the staggered discretisation of the native solver: series layers of K give
// u = <S>/<K> exactly.
tmp<surfaceScalarField> faceMomentumFlux
(
    const fvVectorMatrix& UEqn,
    const surfaceScalarField& rAUf,
    const volScalarField& voidfraction,
    const volScalarField& K,
    const volVectorField& U,
    const surfaceScalarField& phi,
    const bool bdf2
)
{
    const Time& runTime = U.time();
    const TimeCoefficients t(runTime, bdf2);
    surfaceScalarField oldFlux(t.c0*phi.oldTime());
    volVectorField oldMomentum(t.c0*voidfraction.oldTime()*U.oldTime());
    if (t.second)
    {
        oldFlux -= t.c00*phi.oldTime().oldTime();
        oldMomentum -= t.c00*voidfraction.oldTime().oldTime()*U.oldTime().oldTime();
    }
    const surfaceScalarField ddtFaceCorr((oldFlux - fvc::flux(oldMomentum))/runTime.deltaT());
    const surfaceScalarField epsf(fvc::interpolate(voidfraction));
    const surfaceScalarField refFlux(fvc::flux(voidfraction*U));
    // the diagonal that acts on the face velocity alone (c eps/dt and K) taken out of A
    const surfaceScalarField af(fvc::interpolate(UEqn.A() - t.c*voidfraction/runTime.deltaT() - K));
    return refFlux
      + epsf*rAUf*(fvc::flux(UEqn.H() - UEqn.A()*U + K*U) + ddtFaceCorr)
      - rAUf*fvc::interpolate(K)*refFlux
      + rAUf*af*(phi - refFlux);
}

// No flux through a wall: the predicted face flux is set to zero there, so that with the
// zero normal gradient of p_dyn the corrected flux is zero too (the native solver holds the
// wall's face velocity at 0 and has no pressure coefficient across it).
void zeroWallFlux(surfaceScalarField& flux)
{
    const fvMesh& mesh = flux.mesh();
    forAll(mesh.boundary(), patchi)
    {
        if (isA<wallFvPatch>(mesh.boundary()[patchi]))
        {
            flux.boundaryFieldRef()[patchi] = 0;
        }
    }
}

// grad p_dyn at cells as the native solver reports it: Gauss linear (the central difference
// of the two neighbours), and in a cell next to a wall, along the wall normal, the one-sided
// difference across the cell's interior face opposite the wall (a zero-gradient wall value
// would halve it; at rest under gravity the gradient must be rho g in these cells too).
tmp<volVectorField> cellPressureGradient(const volScalarField& p)
{
    const fvMesh& mesh = p.mesh();
    tmp<volVectorField> tgrad(fvc::grad(p));
    volVectorField& grad = tgrad.ref();
    const surfaceScalarField snGrad(fvc::snGrad(p));
    forAll(mesh.boundary(), patchi)
    {
        const fvPatch& patch = mesh.boundary()[patchi];
        if (!isA<wallFvPatch>(patch))
        {
            continue;
        }
        const vectorField n(patch.nf());
        forAll(patch, i)
        {
            const label cell = patch.faceCells()[i];
            for (const label f : mesh.cells()[cell])
            {
                if (f >= mesh.nInternalFaces())
                {
                    continue;
                }
                // the face opposite the wall is the cell's only interior face parallel to
                // it; snGrad is along that face's Sf, which points along n or against it
                const scalar along = (mesh.Sf()[f] & n[i])/mesh.magSf()[f];
                if (mag(along) > 0.5)
                {
                    const scalar normal = snGrad[f]*along;
                    grad[cell] += (normal - (grad[cell] & n[i]))*n[i];
                }
            }
        }
    }
    return tgrad;
}

int main(int argc, char *argv[])
{
    argList::addNote("Gas phase of foamdem's CFD-DEM co-simulation, driven through its exchange");
    argList::addOption("transport", "file|shm", "exchange transport");
    argList::addOption("exchange", "path", "exchange folder (file) or mapped file (shm)");
    argList::addOption("timeout", "s", "give up when foamdem is silent this long (default 3600)");
    argList::addOption("parent", "pid", "foamdem's pid, watched while waiting (default: the parent process)");

    #include "setRootCase.H"
    #include "createTime.H"
    #include "createMesh.H"

    pimpleControl pimple(mesh);

    #include "createFields.H"

    const word transport = args.getOrDefault<word>("transport", "file");
    // in parallel each processor has its own exchange, with its own cells (exchange.H)
    const fileName exchangePath = Pstream::parRun()
        ? args.get<fileName>("exchange")/("processor" + Foam::name(Pstream::myProcNo()))
        : args.get<fileName>("exchange");
    const scalar timeout = args.getOrDefault<scalar>("timeout", 3600);
    const label parent = args.getOrDefault<label>("parent", 0);

    std::unique_ptr<foamdem::Exchange> exchangePtr;
    uint64_t seqIn = 0, seqOut = 0;
    // tell foamdem why we stop, so its error names the cause and not only our exit
    auto fail = [&](const std::string& why)
    {
        if (!exchangePtr) return;
        foamdem::Message e;
        e.kind = foamdem::ERROR;
        e.text = why;
        try { exchangePtr->send(e, ++seqOut); } catch (...) {}
    };
    try
    {
        exchangePtr.reset(new foamdem::Exchange(transport, exchangePath, timeout, pid_t(parent)));
        foamdem::Exchange& exchange = *exchangePtr;
        const label nCells = mesh.nCells();

        Info<< "foamdemFoam: " << returnReduce(nCells, sumOp<label>()) << " cells on "
            << Pstream::nProcs() << " processor(s), transport " << transport << nl << endl;

        // U, the total pressure gradient grad p_dyn + rho_mix g + G and p_dyn, as foamdem
        // reads them after a step (and after a checkpoint is loaded)
        auto stateMessage = [&](uint64_t step, scalar continuity, label pIterations, scalar residual, label pSolves)
        {
            const volVectorField gradP(cellPressureGradient(p)*rhoF + rhoMix*g + meanPressureGradient);
            const size_t n = nCells;
            foamdem::Message out;
            out.kind = foamdem::STATE;
            out.step = step;
            out.time = runTime.value();
            out.dt = runTime.deltaTValue();
            out.cells = n;
            out.layout = "U3,gradp3,p";
            out.stats[0] = continuity;
            out.stats[1] = pIterations;
            out.stats[2] = residual;
            out.stats[3] = pSolves;
            out.data.resize(7*n);
            forAll(U, i)
            {
                for (direction d = 0; d < 3; ++d)
                {
                    out.data[3*i + d] = U[i][d];
                    out.data[3*n + 3*i + d] = gradP[i][d];
                }
                out.data[6*n + i] = p[i]*rhoF.value();
            }
            return out;
        };

        for (;;)
        {
            foamdem::Message m = exchange.receive(++seqIn);
            if (m.kind == foamdem::STOP)
            {
                Info<< "foamdemFoam: stop at step " << m.step << endl;
                break;
            }
            if (m.cells != uint64_t(nCells))
            {
                throw std::runtime_error("cell count " + std::to_string(m.cells) + " from foamdem at step "
                    + std::to_string(m.step) + ", the mesh has " + std::to_string(nCells));
            }
            const size_t n = nCells;
            const size_t expected =
                m.kind == foamdem::INIT ? n
              : m.kind == foamdem::STEP ? 5*n
              : m.kind == foamdem::SAVE ? 0
              : m.layout == "staggered" ? foamdem::staggeredValues(nCells)
              : foamdem::checkpointValues(nCells, foamdem::storedFaces(phi));
            const bool known = m.kind == foamdem::INIT || m.kind == foamdem::STEP
                || m.kind == foamdem::SAVE || m.kind == foamdem::LOAD;
            if (!known || m.data.size() != expected)
            {
                throw std::runtime_error("message kind " + std::to_string(m.kind) + " with "
                    + std::to_string(m.data.size()) + " values at step " + std::to_string(m.step)
                    + " (expected " + std::to_string(expected) + ")");
            }

            if (m.kind == foamdem::INIT)
            {
                // all stored time levels: the first d(eps)/dt is the particles' motion
                forAll(voidfraction, i) { voidfraction[i] = m.data[i]; }
                voidfraction.correctBoundaryConditions();
                voidfraction.oldTime() = voidfraction;
                voidfraction.oldTime().oldTime() = voidfraction;
                phi = fvc::interpolate(voidfraction)*fvc::flux(U);
                foamdem::Message ack;
                ack.kind = foamdem::STATE;
                ack.step = 0;
                ack.cells = n;
                ack.layout = "ack";
                exchange.send(ack, ++seqOut);
                continue;
            }

            if (m.kind == foamdem::SAVE)
            {
                foamdem::Message out;
                out.kind = foamdem::STATE;
                out.step = m.step;
                out.time = runTime.value();
                out.cells = n;
                out.layout = "checkpoint";
                foamdem::saveState(out.data, runTime, voidfraction, U, p, phi);
                exchange.send(out, ++seqOut);
                continue;
            }
            if (m.kind == foamdem::LOAD)
            {
                if (m.layout == "staggered")
                {
                    if (Pstream::parRun())
                    {
                        // the native state's faces are numbered by the whole grid's cells
                        throw std::runtime_error("a native solver's gas state loads on one processor only");
                    }
                    foamdem::loadStaggered(m.data, runTime, voidfraction, U, p, phi, rhoF);
                }
                else
                {
                    foamdem::loadState(m.data, runTime, voidfraction, U, p, phi);
                }
                exchange.send(stateMessage(m.step, 0, 0, 0, 0), ++seqOut);
                continue;
            }

            runTime.setDeltaT(m.dt);
            ++runTime;

            // Shift eps, eps^o, eps^oo down one time level *before* the new values go in:
            // writing through operator[] does not store the old time, and the
            // correctBoundaryConditions() below would then store the new eps as eps^o
            // (d(eps)/dt = c00 (eps^n - eps^n+1)/dt: minus half the particles' displacement
            // of the gas; tests/openfoam.rs, moving_void_fraction_wave...).
            voidfraction.storeOldTimes();
            forAll(voidfraction, i)
            {
                voidfraction[i] = m.data[i];
                K[i] = m.data[n + i]/rhoF.value();
                S[i] = vector(m.data[2*n + 3*i], m.data[2*n + 3*i + 1], m.data[2*n + 3*i + 2])/rhoF.value();
            }
            voidfraction.correctBoundaryConditions();
            K.correctBoundaryConditions();
            S.correctBoundaryConditions();

            label pIterations = 0, pSolves = 0;
            scalar lastResidual = 0;
            while (pimple.loop())
            {
                #include "UEqn.H"
                while (pimple.correct())
                {
                    #include "pEqn.H"
                }
            }

            // zero-mean p_dyn, as the native solver keeps it
            p -= fvc::domainIntegrate(p)/dimensionedScalar("V", dimVolume, gSum(mesh.V()));
            p.correctBoundaryConditions();

            const volScalarField contErr(fvc::div(phi) + fvc::ddt(voidfraction));
            const scalar fluxScale = gSum(mag(phi.primitiveField()));
            const scalar continuity =
                gSum(mag(contErr.primitiveField())*mesh.V().field())/max(fluxScale, SMALL);
            foamdem::Message out = stateMessage(m.step, continuity, pIterations, lastResidual, pSolves);
            exchange.send(out, ++seqOut);

            runTime.write();
        }
    }
    catch (const std::exception& e)
    {
        fail(e.what());
        FatalErrorInFunction << e.what() << exit(FatalError);
    }

    Info<< "End" << nl << endl;
    return 0;
}
