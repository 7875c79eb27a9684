//! # oasmc — the simulation core of oasmc-gym
//!
//! A pure-Rust core (no Python types) for the plants of *Optimal Adaptive
//! Sliding Mode Control for a Class of Nonlinear Affine Systems*: the
//! disturbed damped pendulum (eq. 27) and the cart-pole (eq. 42, corrected as
//! in the project's paper notes). The Python package `oasmc_gym` drives it
//! through the thin bindings in `python/` (feature `python`).
//!
//! | module | what |
//! |---|---|
//! | [`plant`] | `ẋ = f(x) + g(x)u + e·d(t)`: [`plant::Pendulum`], [`plant::CartPole`], Jacobians |
//! | [`integrate`] | RK4 / Euler, substeps, zero-order hold of `u` |
//! | [`trig`] | `sin`/`cos` that vectorize and agree with one env to the bit |
//! | [`disturbance`] | `d(t)`: sine, constant, step, impulse, white and OU noise |
//! | [`reference`] | reference trajectories `x_d(t)` |
//! | [`batch`] | N envs stepped together, Gymnasium vector semantics, optional threads |
//! | [`lanes`] | a batch's SIMD path (opt-in per plant: [`lanes::LanePlant`]), bit-identical to single envs |
//! | [`render`] | anti-aliased RGB frames of both plants (tiny-skia) |
//! | [`rng`] | the episode RNG: `rand_chacha`'s ChaCha8 stream with a one-block buffer |
//! | [`rollout`] | closed-loop episodes of a Rust controller, all in Rust |
//! | [`episode`] | reward, termination, reset distribution, seeded RNG |
//! | [`seeding`] | the core seed of a Gymnasium seed, as numpy derives it |
//! | [`control`] | LQR (CARE, DARE), SMC and OASMC |
//! | [`error`] | the error type; nothing here panics on user input |

pub mod batch;
pub mod control;
pub mod disturbance;
pub mod episode;
pub mod error;
pub mod integrate;
pub mod lanes;
pub mod limits;
pub mod plant;
pub mod reference;
pub mod render;
pub mod rng;
pub mod rollout;
pub mod seeding;
pub mod trig;

#[cfg(feature = "python")]
mod python;

pub use error::{Error, Result};
