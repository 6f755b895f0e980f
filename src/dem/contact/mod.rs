//! Contact laws, one file per model (LIGGGHTS-style): the normal/tangential spring-dashpot
//! with a Coulomb slider, and the optional rolling resistance.
//!
//! Every contact function takes the pair in the frame of particle `i` and returns the
//! force and torque on `i` (and the tangential torque on `j`). Swapping `i` and `j`
//! negates every input exactly, and the arithmetic is written so that the result, and the
//! tangential spring, are then negated bitwise. The half neighbour list evaluates each
//! pair once, from its lower slot, and applies the opposite force to the partner; the
//! symmetry is what lets a spring change owner across a rebuild (it is negated) without
//! changing the trajectory beyond round-off.

pub mod linear_spring_dashpot;
pub mod rolling;

pub use linear_spring_dashpot::{ContactLaw, ContactParams, PairKinematics, PairResult};
pub use rolling::RollingResistance;
