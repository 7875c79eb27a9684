//! Closed-loop episodes of a Rust controller on an environment, run entirely
//! in Rust. Each step does exactly what a Python loop over `env.step(
//! controller.predict(obs))` does: the controller sees the `f32` observation,
//! its command becomes the `f32` normalized action, and the env applies it, so
//! the two give the same trajectory to the last bit. A law that is not finite
//! is an error at its step, as it is for `predict` and for the env's `step`.

use nalgebra::SVector;

use crate::control::{Controller, ControllerState, Diagnostics, SlidingPlant};
use crate::episode::Env;
use crate::error::Result;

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
///
/// # Errors
///
/// A law that is not finite at step `k` ([`Controller::finite_law`]: an
/// [`crate::Error::InvalidParameter`] naming `the observation at rollout step k`,
/// the observed state, the time and the value of `u`). The env is then left
/// after step `k − 1`, not stepped with the bad command (as [`Env::step`]
/// refuses a non-finite action), and `st` has taken step `k`.
pub fn rollout<P: SlidingPlant<N>, const N: usize>(
    env: &mut Env<P, N>,
    ctrl: &Controller<P, N>,
    st: &mut ControllerState,
    max_steps: usize,
) -> Result<Trajectory<N>> {
    let cap = max_steps.min(crate::limits::MAX_ROLLOUT_STEPS);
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
    let consts = ctrl.surface_constants();
    for k in 0..max_steps {
        tr.s_true
            .push(ctrl.surface_with(&consts, env.time(), &env.state()));
        let obs = env.observation();
        let x = SVector::<f64, N>::from_fn(|i, _| f64::from(obs[i]));
        let u = ctrl.control_step_with(&consts, st, &x);
        let u = ctrl.finite_law(
            u,
            format_args!("the observation at rollout step {k}"),
            env.time(),
            &x,
        )?;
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
    Ok(tr)
}

#[cfg(test)]
mod tests {
    use nalgebra::SMatrix;

    use super::*;
    use crate::control::{ControllerKind, ControllerParams};
    use crate::episode::{EnvConfig, FallPenalty};
    use crate::integrate::Integrator;
    use crate::plant::Pendulum;

    fn pendulum_env() -> Env<Pendulum, 2> {
        let cfg = EnvConfig {
            nominal: Pendulum::default(),
            dt: 0.01,
            substeps: 10,
            integrator: Integrator::Rk4,
            disturbance: vec![],
            reference: vec![],
            max_input: 20.0,
            q: SMatrix::<f64, 2, 2>::identity(),
            r: 1.0,
            param_ranges: vec![],
            init_low: SVector::zeros(),
            init_high: SVector::zeros(),
            limits: SVector::from([f64::INFINITY; 2]),
            obs_high: SVector::from([std::f64::consts::PI, 1e6]),
            wrap_angle: Some(0),
            obs_noise_std: SVector::zeros(),
            fall_penalty: FallPenalty::Constant(0.0),
            horizon_steps: 0,
        };
        Env::new(cfg, 0).unwrap()
    }

    /// An LQR gain K = [−1e308, 0]: u = 1e308·θ is finite (and saturates)
    /// until |θ| passes 1.8, then +inf.
    fn overflowing_lqr(env: &Env<Pendulum, 2>) -> Controller<Pendulum, 2> {
        let params = ControllerParams {
            gain: Some(vec![-1e308, 0.0]),
            ..ControllerParams::default()
        };
        Controller::new(ControllerKind::Lqr, &params, env).unwrap()
    }

    #[test]
    fn a_non_finite_law_is_an_error_at_its_step() {
        let mut env = pendulum_env();
        let ctrl = overflowing_lqr(&env);
        env.reset(Some(SVector::from([0.1, 0.0])), None).unwrap();
        let mut st = ctrl.initial_state();
        let err = rollout(&mut env, &ctrl, &mut st, 500).unwrap_err().to_string();
        // The same run stepped by hand: the first step whose law is not finite.
        let mut env2 = pendulum_env();
        env2.reset(Some(SVector::from([0.1, 0.0])), None).unwrap();
        let mut st2 = ctrl.initial_state();
        let mut k = 0;
        loop {
            let obs = env2.observation();
            let x = SVector::<f64, 2>::from_fn(|i, _| f64::from(obs[i]));
            let u = ctrl.control_step(&mut st2, &x);
            if !u.is_finite() {
                break;
            }
            let out = env2.step(f64::from(ctrl.action(u))).unwrap();
            assert!(!out.terminated && k < 500, "the law must overflow first");
            k += 1;
        }
        assert!(k > 0, "the start state must be fine");
        let want = format!("the observation at rollout step {k} = ");
        assert!(err.starts_with(&want), "{err}");
        assert!(err.contains("non-finite control law (u = inf)"), "{err}");
        // The env was not stepped with the bad command: it is where the hand-run one is.
        assert_eq!(env.steps(), k as u64);
        assert_eq!(env.state(), env2.state());
    }
}
