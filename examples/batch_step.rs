//! Times `BatchEnv::step_into` of cart-poles configured as Gymnasium's CartPole-v1
//! (`benchmarks/throughput.py`'s equal physics) with random ±1 actions, one thread or more:
//! `cargo run --release --example batch_step -- N [THREADS] [SECONDS]`.
use std::mem::MaybeUninit;
use std::time::Instant;

use nalgebra::{SMatrix, SVector};
use oasmc::batch::{AutoresetMode, BatchEnv, StepOut};
use oasmc::episode::{Env, EnvConfig, FallPenalty};
use oasmc::integrate::Integrator;
use oasmc::plant::{CartPole, CartPoleModel};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).map_or(65536, |s| s.parse().unwrap());
    let threads: usize = args.get(2).map_or(1, |s| s.parse().unwrap());
    let seconds: f64 = args.get(3).map_or(2.0, |s| s.parse().unwrap());
    let th = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
    let cfg = EnvConfig {
        nominal: CartPole {
            g: 9.8,
            cart_mass: 1.0,
            pole_mass: 0.1,
            length: 1.0,
            model: CartPoleModel::RigidRod,
        },
        dt: 0.02,
        substeps: 1,
        integrator: Integrator::Euler,
        disturbance: vec![],
        reference: vec![],
        max_input: 10.0,
        q: SMatrix::<f64, 4, 4>::identity(),
        r: 1.0,
        param_ranges: vec![],
        init_low: SVector::from([-0.05; 4]),
        init_high: SVector::from([0.05; 4]),
        limits: SVector::from([2.4, 1e6, th, 1e6]),
        obs_high: SVector::from([4.8, 2e6, 2.0 * th, 2e6]),
        wrap_angle: None,
        obs_noise_std: SVector::zeros(),
        fall_penalty: FallPenalty::RemainingHorizon,
        horizon_steps: 500,
    };
    let first = Env::new(cfg, 0).unwrap();
    let envs: Vec<_> = (0..n as u64)
        .map(|i| {
            let mut e = first.clone();
            e.seed(i);
            e
        })
        .collect();
    let mut b = BatchEnv::new(envs, AutoresetMode::NextStep, Some(500))
        .unwrap()
        .with_lanes();
    b.set_threads(threads).unwrap();
    b.reset(None, None).unwrap();
    let rows = 64;
    let mut s = 0x9E3779B97F4A7C15u64;
    let acts: Vec<Vec<f64>> = (0..rows)
        .map(|_| {
            (0..n)
                .map(|_| {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    if s & 1 == 0 {
                        -1.0
                    } else {
                        1.0
                    }
                })
                .collect()
        })
        .collect();
    let mut obs = vec![MaybeUninit::<f32>::uninit(); n * 4];
    let mut reward = vec![MaybeUninit::<f64>::uninit(); n];
    let mut term = vec![MaybeUninit::<bool>::uninit(); n];
    let mut trunc = vec![MaybeUninit::<bool>::uninit(); n];
    let mut t = vec![MaybeUninit::<f64>::uninit(); n];
    let mut u = vec![MaybeUninit::<f64>::uninit(); n];
    let mut d = vec![MaybeUninit::<f64>::uninit(); n];
    let mut div = vec![MaybeUninit::<bool>::uninit(); n];
    let mut step = |k: usize, b: &mut BatchEnv<CartPole, 4>| {
        b.step_into(
            &acts[k % rows],
            StepOut {
                obs: &mut obs,
                reward: &mut reward,
                terminated: &mut term,
                truncated: &mut trunc,
                t: &mut t,
                u: &mut u,
                d: &mut d,
                diverged: &mut div,
            },
        )
        .unwrap();
    };
    for k in 0..20 {
        step(k, &mut b);
    }
    let mut best = f64::INFINITY;
    let mut all = Vec::new();
    let t0 = Instant::now();
    let mut k = 0;
    while t0.elapsed().as_secs_f64() < seconds {
        let reps = (1 << 22) / n + 1;
        let s0 = Instant::now();
        for _ in 0..reps {
            step(k, &mut b);
            k += 1;
        }
        let ns = s0.elapsed().as_secs_f64() / (reps * n) as f64 * 1e9;
        best = best.min(ns);
        all.push(ns);
    }
    all.sort_by(f64::total_cmp);
    println!(
        "N={n} threads={threads}: {:.2} ns per sub-env step (median of {}), best {best:.2}",
        all[all.len() / 2],
        all.len()
    );
}
