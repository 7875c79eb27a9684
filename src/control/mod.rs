//! The paper's controllers: LQR (eqs. 19–21), sliding mode control
//! (eqs. 2–6, 23–24, 33–34, 44–48) and OASMC (eqs. 22, 25–26, 35–41, 49–50).
//!
//! * [`lqr`]: CARE / DARE solvers and gains.
//! * [`smc`]: sliding surfaces and switching functions of each plant.
//! * [`controller`]: the four controllers behind one type, with their
//!   per-episode adaptive state, and learned policies as controllers.
//! * [`mlp`]: the multilayer-perceptron policy of learned agents.

pub mod controller;
pub mod lqr;
pub mod mlp;
pub mod smc;

pub use controller::{
    AdaptationMode, Controller, ControllerKind, ControllerParams, ControllerState, ControllerStates,
    Diagnostics, Observation,
};
pub use mlp::{Activation, Dense, Mlp, ObsNormalization, OutputTransform};
pub use smc::{Equivalent, SlidingPlant, Switching};
