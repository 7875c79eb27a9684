//! Closed-loop episodes of a Rust controller on an environment, run entirely
//! in Rust. Each step does exactly what a Python loop over `env.step(
//! controller.predict(obs))` does: the controller sees the `f32` observation,
//! its command becomes the `f32` normalized action, and the env applies it, so
//! the two give the same trajectory to the last bit.

use nalgebra::SVector;

use crate::control::{Controller, ControllerState, Diagnostics, SlidingPlant};
use crate::episode::Env;

/// One closed-loop episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory<const N: usize> {
    /// Times `k·dt`, `steps + 1` of them.
    pub t: Vec<f64>,
    /// True states, `steps + 1` of them (the first is the state at the call).
    pub x: Vec<SVector<f64, N>>,
    /// Normalized actions sent to the env.
    pub action: Vec<f32>,
    /// Inputs applied (after saturation), physical units.
    pub u: Vec<f64>,
    /// Disturbance at the start of each step.
    pub d: Vec<f64>,
    /// Rewards.
    pub reward: Vec<f64>,
    /// The controller's diagnostics at each step (its `s` is computed from
    /// the observation, so it includes the measurement noise).
    pub diag: Vec<Diagnostics>,
    /// The sliding variable of the controller's surface at the true state,
    /// before each step, at the env's time (`s` uses the controller's own
    /// clock: the two agree when both start the episode together, as
    /// `oasmc_gym.rollout` makes them).
    pub s_true: Vec<f64>,
    /// Whether the episode terminated (fell, left the track, diverged).
    pub terminated: bool,
    /// Whether it diverged (non-finite state).
    pub diverged: bool,
}

impl<const N: usize> Trajectory<N> {
    /// Control steps taken.
    pub fn steps(&self) -> usize {
        self.u.len()
    }
}

/// Runs `ctrl` on `env` from its current state for at most `max_steps`
/// steps, stopping early when the episode terminates.
pub fn rollout<P: SlidingPlant<N>, const N: usize>(
    env: &mut Env<P, N>,
    ctrl: &Controller<P, N>,
    st: &mut ControllerState,
    max_steps: usize,
) -> Trajectory<N> {
    let cap = max_steps.min(10_000_000);
    let mut tr = Trajectory {
        t: Vec::with_capacity(cap + 1),
        x: Vec::with_capacity(cap + 1),
        action: Vec::with_capacity(cap),
        u: Vec::with_capacity(cap),
        d: Vec::with_capacity(cap),
        reward: Vec::with_capacity(cap),
        diag: Vec::with_capacity(cap),
        s_true: Vec::with_capacity(cap),
        terminated: false,
        diverged: false,
    };
    tr.t.push(env.time());
    tr.x.push(env.state());
    for _ in 0..max_steps {
        tr.s_true.push(ctrl.surface(env.time(), &env.state()));
        let obs = env.observation();
        let x = SVector::<f64, N>::from_fn(|i, _| f64::from(obs[i]));
        let u = ctrl.control_step(st, &x);
        let a = ctrl.action(u);
        let out = env.step_input(f64::from(a) * env.config().max_input);
        tr.action.push(a);
        tr.u.push(out.u);
        tr.d.push(out.d);
        tr.reward.push(out.reward);
        tr.diag.push(st.last);
        tr.t.push(out.t);
        tr.x.push(out.state);
        if out.terminated {
            tr.terminated = true;
            tr.diverged = out.diverged;
            break;
        }
    }
    tr
}
