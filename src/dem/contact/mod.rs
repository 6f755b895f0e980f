//! Contact laws, one file per model (LIGGGHTS-style): the normal/tangential spring-dashpot
//! with a Coulomb slider, and the optional rolling resistance.
//!
//! Every contact function takes the pair in the frame of particle `i` and returns the
//! force and torque on `i`. Swapping `i` and `j` negates every input exactly, and the
//! arithmetic is written so that the result is then negated bitwise: a full neighbour
//! list (each pair computed twice, once from each side) then conserves momentum to
//! round-off with no write to the other particle, so the force loop needs no locks.

pub mod linear_spring_dashpot;
pub mod rolling;

pub use linear_spring_dashpot::{ContactLaw, ContactParams, PairKinematics, PairResult};
pub use rolling::RollingResistance;
