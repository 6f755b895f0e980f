//! The coupled gas-particle stage: one fluid step of the gas, then the DEM substeps it
//! spans with the gas-particle force applied (implicit drag, buoyancy, the momentum source
//! returned to the gas). It knows its own stages (DEM, mapping, drag, fluid) and never the
//! scene; `crate::pipeline` builds it from a resolved scene and owns the run loop.

pub mod coupled;
pub mod decomposed;
pub mod root_fluid;
