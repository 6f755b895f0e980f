//! Microscopic drag laws, one file each, formulas as in docs/physics.md section 3.
//! Polydisperse mixtures: every law is evaluated with the particle's own diameter and the
//! local phi; no polydisperse correction factor (such as Beetstra's y_i) is applied.

mod beetstra;
mod di_felice;
mod gidaspow;
mod koch_hill;
mod schiller_naumann;
mod tang;
mod tenneti;
mod wen_yu;

pub use beetstra::Beetstra;
pub use di_felice::DiFelice;
pub use gidaspow::Gidaspow;
pub use koch_hill::KochHill;
pub use schiller_naumann::SchillerNaumann;
pub use tang::Tang;
pub use tenneti::Tenneti;
pub use wen_yu::WenYu;
