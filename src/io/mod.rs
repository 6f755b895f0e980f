//! Files foamdem writes: VTK XML for ParaView, CSV time series; every whole-file write is
//! atomic (temporary file in the same folder, then rename).

pub mod atomic;
pub mod lock;
pub mod sealed;
pub mod series;
pub mod snapshot;
pub mod vtk;
