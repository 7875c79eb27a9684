//! The fuzz harness of the `oasmc` core: structured inputs and the code that
//! drives the public API with them and checks its invariants.
//!
//! One file, two users:
//!
//! * the fuzz crate (`fuzz/src/lib.rs`), where the input types derive
//!   `arbitrary::Arbitrary` and the libFuzzer targets in `fuzz/fuzz_targets/`
//!   decode their bytes into them;
//! * the main crate's integration test `tests/fuzz_regressions.rs`, which
//!   includes this file and replays the inputs saved in `fuzz/regressions/`
//!   (postcard-encoded [`Case`]s) through the same [`run`] the fuzz targets call.
//!   It is compiled with `cfg(test)`, which switches the `arbitrary` derives
//!   off (`cfg_attr(not(test), …)`): the main crate does not depend on
//!   `arbitrary`, and needs not.
//!
//! An invariant violation is a panic whose message starts with `[kind]`. Setting
//! `OASMC_FUZZ_IGNORE=kind1,kind2` (fuzzing only) makes those kinds end the
//! input quietly instead, so that a known bug does not hide the next one.
#![allow(dead_code)] // some helpers are used by the fuzz crate only

use std::fmt;
use std::sync::OnceLock;

use nalgebra::{DMatrix, SVector};
use std::mem::MaybeUninit;

use oasmc::batch::{AutoresetMode, BatchEnv, StepBuffers, StepOut, SubStep};
use oasmc::control::lqr;
use oasmc::control::{
    AdaptationMode, Controller, ControllerKind, ControllerParams, ControllerState, Equivalent, SlidingPlant,
    Switching,
};
use oasmc::disturbance::DisturbanceSpec;
use oasmc::episode::{Env, EnvConfig, FallPenalty, StepOutcome};
use oasmc::integrate::Integrator;
use oasmc::plant::{CartPole, CartPoleModel, LanePlant, Pendulum};
use oasmc::reference::ReferenceSpec;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

// ---------------------------------------------------------------------------
// Limits that keep one input cheap (libFuzzer wants thousands of runs a second).

/// Most operations taken from one input.
pub const MAX_OPS: usize = 48;
/// Most physics substeps (summed over every env step) of one input; a step
/// is always allowed when nothing was spent yet, so `substeps = 100_000` runs.
pub const WORK_BUDGET: u64 = 200_000;
/// Most sub-envs listed in a batch input.
pub const MAX_ENVS: usize = 4;
/// Most copies of each listed sub-env in a batch (`BatchCase::copies`): up to
/// 160 sub-envs, runs of up to 40 that share a configuration (the SIMD lanes
/// take runs of 8 to 64).
pub const MAX_COPIES: usize = 40;

// ---------------------------------------------------------------------------
// Reporting.

/// An invariant violation of an ignored kind ended the input early.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Skip;

/// What every harness function returns.
pub type R = Result<(), Skip>;

/// The kinds named in `OASMC_FUZZ_IGNORE` (comma separated; `all` for every kind).
pub fn ignored(kind: &str) -> bool {
    static IGNORE: OnceLock<Vec<String>> = OnceLock::new();
    IGNORE
        .get_or_init(|| {
            std::env::var("OASMC_FUZZ_IGNORE")
                .map(|v| {
                    v.split(',')
                        .map(|s| s.trim().to_string())
                        .filter(|s| !s.is_empty())
                        .collect()
                })
                .unwrap_or_default()
        })
        .iter()
        .any(|k| k == kind || k == "all")
}

/// Fails the input with `[kind] message` unless `cond` holds.
macro_rules! check {
    ($cond:expr, $kind:literal, $($fmt:tt)+) => {{
        let ok: bool = $cond;
        if !ok {
            if ignored($kind) {
                return Err(Skip);
            }
            panic!("[{}] {}", $kind, format!($($fmt)+));
        }
    }};
}

// ---------------------------------------------------------------------------
// Input types.

/// An `f64` that the fuzzer draws from a mix of small "nice" values, special
/// values (0, ±0, NaN, ±inf, huge, subnormal, the validation boundaries),
/// log-uniform magnitudes and raw bit patterns.
#[derive(Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct F(pub f64);

impl fmt::Debug for F {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.0)
    }
}

/// Special values [`F`] picks from.
pub const SPECIAL: &[f64] = &[
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.5,
    2.0,
    10.0,
    -10.0,
    100.0,
    0.01,
    1e-7,
    9.99e-8,
    1e-9,
    1e-12,
    1e-100,
    1e-300,
    f64::MIN_POSITIVE,
    5e-324,
    f64::EPSILON,
    3.4e38,
    f32::MAX as f64,
    3.5e38,
    1e38,
    1e100,
    1.01e100,
    1e150,
    1e154,
    1e155,
    1e200,
    1e300,
    1e308,
    f64::MAX,
    -f64::MAX,
    -1e300,
    -1e200,
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    std::f64::consts::PI,
    -std::f64::consts::PI,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::TAU,
    3.0 * std::f64::consts::PI,
    100_000.0,
    100_001.0,
    1e6,
    9.8,
    1.5,
    -0.5,
    0.2,
    1e-5,
    50.0,
    20.0,
    1e12,
];

#[cfg(not(test))]
impl<'a> arbitrary::Arbitrary<'a> for F {
    fn arbitrary(u: &mut arbitrary::Unstructured<'a>) -> arbitrary::Result<Self> {
        let tag: u8 = u.arbitrary()?;
        let v = match tag {
            0..=95 => {
                let v: i16 = u.arbitrary()?;
                let shift: u8 = u.arbitrary()?;
                f64::from(v) / f64::from(1u32 << (shift % 12))
            }
            96..=175 => SPECIAL[usize::from(tag - 96) % SPECIAL.len()],
            176..=223 => {
                let e: i16 = u.int_in_range(-330..=310)?;
                let m: u16 = u.arbitrary()?;
                let neg: bool = u.arbitrary()?;
                let v = (1.0 + f64::from(m) / 65536.0 * 9.0) * 10f64.powi(i32::from(e));
                if neg {
                    -v
                } else {
                    v
                }
            }
            _ => f64::from_bits(u.arbitrary()?),
        };
        Ok(F(v))
    }

    fn size_hint(_depth: usize) -> (usize, Option<usize>) {
        (1, Some(9))
    }
}

/// A name: one of a table of known names (by index), or any string.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub enum Name {
    /// `table[i % table.len()]`.
    Known(u8),
    /// Any string (at most 24 characters are used).
    Other(String),
    /// Index `i % n` of the table followed by [`LATER_NAMES`] (`n` names in all): names
    /// added after regressions were stored, so that `Known` keeps its meaning in every
    /// stored `.case` (a variant appended to the enum leaves their encoding valid).
    Later(u8),
}

/// Names the tables gained later (the random sine's kind and its keys); see [`Name::Later`].
const LATER_NAMES: &[&str] = &[
    "random_sine",
    "amplitude_low",
    "amplitude_high",
    "frequency_low",
    "frequency_high",
    "phase_low",
    "phase_high",
];

impl Name {
    fn resolve(&self, table: &[&str]) -> String {
        match self {
            Name::Known(i) => table[usize::from(*i) % table.len()].to_string(),
            Name::Other(s) => s.chars().take(24).collect(),
            Name::Later(i) => {
                let j = usize::from(*i) % (table.len() + LATER_NAMES.len());
                table
                    .get(j)
                    .copied()
                    .unwrap_or_else(|| LATER_NAMES[j - table.len()])
                    .to_string()
            }
        }
    }
}

const DIST_KINDS: &[&str] = &[
    "sine",
    "constant",
    "step",
    "impulse",
    "white_noise",
    "ou",
    "ornstein_uhlenbeck",
];
const REF_KINDS: &[&str] = &["constant", "sine", "step"];
const KEYS: &[&str] = &[
    "amplitude",
    "frequency",
    "phase",
    "value",
    "time",
    "duration",
    "std",
    "tau",
    "offset",
    "coordinate",
];

/// A disturbance term, built with `DisturbanceSpec::from_params`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct DistInput {
    pub kind: Name,
    pub params: Vec<(Name, F)>,
}

/// A reference term, built with `ReferenceSpec::from_params`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct RefInput {
    pub kind: Name,
    pub params: Vec<(Name, F)>,
    /// The allowed coordinates passed to `from_params` (default: the plant's).
    pub positions: Option<Vec<u8>>,
}

/// Changes to the baseline plant.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct PlantInput {
    /// Fields set directly (pendulum g, l, m, b; cart-pole g, M, m, L): only
    /// `Env::new`'s validation stands between them and the dynamics.
    pub fields: [Option<F>; 4],
    /// Cart-pole: the point-mass model.
    pub point_mass: bool,
    /// `set_param(name, value)` calls (errors ignored).
    pub set: Vec<(Name, F)>,
}

/// Changes to the baseline `Q`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct QInput {
    pub diag: [Option<F>; 4],
    /// `(i, j, value, symmetric)`: `Q[i, j] = value` (and `Q[j, i]` too if symmetric).
    pub off: Vec<(u8, u8, F, bool)>,
}

/// An `EnvConfig`: the plant's baseline (a valid config) with these changes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct ConfigInput {
    pub plant: PlantInput,
    pub dt: Option<F>,
    pub substeps: Option<u32>,
    pub euler: bool,
    pub disturbance: Vec<DistInput>,
    pub reference: Vec<RefInput>,
    pub max_input: Option<F>,
    pub q: QInput,
    pub r: Option<F>,
    pub param_ranges: Vec<(Name, F, F)>,
    pub init_low: [Option<F>; 4],
    pub init_high: [Option<F>; 4],
    pub limits: [Option<F>; 4],
    pub obs_high: [Option<F>; 4],
    /// `Some(None)`: no wrapping; `Some(Some(i))`: wrap index `i % (N + 1)`.
    pub wrap_angle: Option<Option<u8>>,
    /// `Some(None)`: `RemainingHorizon`; `Some(Some(p))`: `Constant(p)`.
    pub fall_penalty: Option<Option<F>>,
    pub horizon_steps: Option<u64>,
}

/// Arguments of `Env::reset`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct ResetInput {
    pub state: Option<[F; 4]>,
    pub bounds: Option<([F; 4], [F; 4])>,
}

/// One operation on a single env.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub enum EnvOp {
    Step(F),
    StepInput(F),
    Reset(ResetInput),
    Seed(u64),
    Horizon(u64),
    RoundTrip,
}

/// Target `env`: one env, reset and stepped.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct EnvCase {
    pub cartpole: bool,
    pub cfg: ConfigInput,
    pub seed: u64,
    pub reset: ResetInput,
    pub ops: Vec<EnvOp>,
}

/// One sub-env of a batch.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct SubEnvInput {
    pub cfg: ConfigInput,
    pub seed: u64,
}

/// One operation on a batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub enum BatchOp {
    /// `step(actions[..len])`, `len` defaulting to the batch size.
    Step {
        actions: [F; 4],
        len: Option<u8>,
    },
    /// `reset(mask, states)`, each of length `len` (default: the batch size).
    Reset {
        mask: Option<[bool; 4]>,
        states: Option<[[F; 4]; 4]>,
        len: Option<u8>,
    },
    Seed {
        env: u8,
        seed: u64,
    },
    Horizon {
        env: u8,
        steps: u64,
    },
    /// postcard round trip of the whole batch (its `Serialize` / `Deserialize`).
    RoundTrip,
    /// `step_into(actions[..len], buffers)` (the caller's buffers, as the
    /// Python vector env passes them); `bad_buffer: Some(k)` gives buffer
    /// `k % 8` one element too many.
    StepInto {
        actions: [F; 4],
        len: Option<u8>,
        bad_buffer: Option<u8>,
    },
}

/// Target `batch`: a `BatchEnv` of a few sub-envs.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct BatchCase {
    pub cartpole: bool,
    pub envs: Vec<SubEnvInput>,
    /// Every sub-env gets the first one's config.
    pub same_config: bool,
    /// 0 NextStep, 1 SameStep, 2 Disabled (mod 3).
    pub mode: u8,
    pub max_episode_steps: Option<u8>,
    /// `set_threads(1 + t % 3)`.
    pub threads: Option<u8>,
    pub ops: Vec<BatchOp>,
    /// Each listed sub-env appears `1 + copies % MAX_COPIES` times in a row
    /// (each copy with its own seed): batches of 64 and more sub-envs, whose
    /// runs of shared configurations step in SIMD lanes. Last, so that the
    /// saved cases from before it decode with one zero byte appended.
    pub copies: u8,
}

/// `ControllerParams`, field by field.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct CtrlParamsInput {
    pub lam: Option<Vec<F>>,
    /// 0 sign, 1 sat, 2 tanh (mod 3).
    pub switching: Option<u8>,
    pub linear: bool,
    pub k1: Option<F>,
    pub phi: Option<F>,
    pub psi1: Option<F>,
    pub psi2: Option<F>,
    pub k1_min: Option<F>,
    pub k1_max: Option<F>,
    pub phi_min: Option<F>,
    pub phi_max: Option<F>,
    pub paper: bool,
    pub known_disturbance: bool,
    pub q: Option<Vec<F>>,
    pub r: Option<F>,
    pub gain: Option<Vec<F>>,
    pub discrete: bool,
}

/// One operation of the controller target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub enum CtrlOp {
    /// `control(st, t, x)` at an arbitrary time and measured state.
    Control {
        t: F,
        x: [F; 4],
    },
    /// `control_step(st, x)`.
    ControlStep {
        x: [F; 4],
    },
    /// `steps` closed-loop steps on the env: `step_input(control_step(env.state()))`.
    Closed {
        steps: u8,
    },
    /// `steps` closed-loop steps through `action` and `Env::step`.
    ClosedAction {
        steps: u8,
    },
    /// `rollout::rollout(env, ctrl, st, steps)`.
    Rollout {
        steps: u8,
    },
    Surface {
        t: F,
        x: [F; 4],
    },
    Restart,
    ResetEnv(ResetInput),
    ClosedLoopMatrix,
}

/// Target `controller`: `Controller::new` on an env, then its law.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct CtrlCase {
    pub cartpole: bool,
    pub cfg: ConfigInput,
    pub seed: u64,
    pub reset: ResetInput,
    /// 0 lqr, 1 smc, 2 osmc, 3 oasmc, 4 zero (mod 5).
    pub kind: u8,
    pub params: CtrlParamsInput,
    pub ops: Vec<CtrlOp>,
}

/// Target `lqr`: the Riccati solvers on small matrices.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(not(test), derive(arbitrary::Arbitrary))]
pub struct LqrCase {
    /// `n = 1 + n % 4`.
    pub n: u8,
    /// `m = 1 + m % 2`.
    pub m: u8,
    pub a: Vec<F>,
    pub b: Vec<F>,
    pub q: Vec<F>,
    pub r: Vec<F>,
    /// How `Q` is formed from its numbers: 0 as is, 1 `(X + Xᵀ)/2`, 2 `X Xᵀ`, 3 `diag |x|` (mod 4).
    pub q_mode: u8,
    /// Likewise for `R`.
    pub r_mode: u8,
    /// Explicit shapes `(rows, cols)` of A, B, Q, R (each `% 6`) instead of the consistent ones.
    pub shapes: Option<[u8; 8]>,
}

/// Whatever one fuzz target runs on one input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(clippy::large_enum_variant)] // one per run
pub enum Case {
    Env(EnvCase),
    Batch(BatchCase),
    Controller(CtrlCase),
    Lqr(LqrCase),
    /// Target `state_bytes`: `data[0] % 6` picks what the rest decodes as.
    StateBytes(Vec<u8>),
}

/// Runs one case (what the fuzz targets and the replay test call).
pub fn run(case: &Case) -> R {
    match case {
        Case::Env(c) => {
            if c.cartpole {
                run_env::<CartPole, 4>(c)
            } else {
                run_env::<Pendulum, 2>(c)
            }
        }
        Case::Batch(c) => {
            if c.cartpole {
                run_batch::<CartPole, 4>(c)
            } else {
                run_batch::<Pendulum, 2>(c)
            }
        }
        Case::Controller(c) => {
            if c.cartpole {
                run_controller::<CartPole, 4>(c)
            } else {
                run_controller::<Pendulum, 2>(c)
            }
        }
        Case::Lqr(c) => run_lqr(c),
        Case::StateBytes(b) => run_state_bytes(b),
    }
}

/// The text of a panic payload.
pub fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else {
        "(non-string panic payload)".into()
    }
}

/// Runs `case` on its own thread and waits at most `limit`: `Err(message)` for
/// a failure (an invariant violation or any other panic) or a hang (the thread
/// is then left running; it ends with the process).
pub fn run_bounded(case: &Case, limit: std::time::Duration) -> Result<(), String> {
    let (tx, rx) = std::sync::mpsc::channel();
    let case = case.clone();
    std::thread::Builder::new()
        .name("fuzz-case".into())
        .spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&case)));
            let _ = tx.send(match r {
                Ok(Ok(())) => Ok(()),
                Ok(Err(Skip)) => Err("skipped: OASMC_FUZZ_IGNORE names the kind that fired".into()),
                Err(p) => Err(panic_message(&*p)),
            });
        })
        .expect("spawn a thread");
    match rx.recv_timeout(limit) {
        Ok(r) => r,
        Err(_) => Err(format!("[hang] the case did not finish within {limit:?}")),
    }
}

/// A few ordinary cases (baseline configs, plain operations) that must pass.
pub fn baseline_cases() -> Vec<Case> {
    let ops = vec![
        EnvOp::Step(F(0.5)),
        EnvOp::StepInput(F(-3.0)),
        EnvOp::RoundTrip,
        EnvOp::Reset(ResetInput::default()),
        EnvOp::Step(F(1.0)),
    ];
    let mut out = Vec::new();
    for cartpole in [false, true] {
        out.push(Case::Env(EnvCase {
            cartpole,
            ops: ops.clone(),
            ..EnvCase::default()
        }));
        out.push(Case::Batch(BatchCase {
            cartpole,
            envs: vec![SubEnvInput::default(), SubEnvInput::default()],
            mode: 1,
            max_episode_steps: Some(3),
            ops: vec![
                BatchOp::Reset {
                    mask: None,
                    states: None,
                    len: None,
                };
                1
            ]
            .into_iter()
            .chain((0..5).map(|_| BatchOp::Step {
                actions: [F(0.3); 4],
                len: None,
            }))
            .chain([BatchOp::RoundTrip])
            .collect(),
            ..BatchCase::default()
        }));
        for kind in 0..5 {
            out.push(Case::Controller(CtrlCase {
                cartpole,
                kind,
                ops: vec![
                    CtrlOp::Closed { steps: 5 },
                    CtrlOp::Rollout { steps: 5 },
                    CtrlOp::ClosedLoopMatrix,
                ],
                ..CtrlCase::default()
            }));
        }
    }
    // Batches of 72 sub-envs (two listed, 36 copies each: SIMD lanes and their
    // scalar tails) in every autoreset mode, through `step` and `step_into`,
    // with short episodes (autoresets) and two threads in one of them.
    let step = |a: f64| BatchOp::Step {
        actions: [F(a), F(-a), F(0.5 * a), F(1.0)],
        len: None,
    };
    let step_into = |a: f64, bad_buffer: Option<u8>| BatchOp::StepInto {
        actions: [F(a), F(0.2), F(-a), F(-1.0)],
        len: None,
        bad_buffer,
    };
    let reset = BatchOp::Reset {
        mask: None,
        states: None,
        len: None,
    };
    for cartpole in [false, true] {
        for mode in 0..3 {
            let mut ops = vec![reset.clone()];
            for k in 0..9 {
                let a = 0.9 - 0.2 * f64::from(k);
                ops.push(if k % 2 == 0 { step(a) } else { step_into(a, None) });
            }
            ops.extend([step_into(0.3, Some(mode * 3)), reset.clone()]);
            ops.extend((0..5).map(|k| step_into(-0.7 + 0.3 * f64::from(k), None)));
            ops.extend([BatchOp::RoundTrip, step(0.1)]);
            out.push(Case::Batch(BatchCase {
                cartpole,
                envs: vec![
                    SubEnvInput::default(),
                    SubEnvInput {
                        seed: 9,
                        ..SubEnvInput::default()
                    },
                ],
                same_config: mode == 2,
                mode,
                max_episode_steps: Some(6),
                threads: (mode == 1).then_some(1),
                ops,
                copies: 35,
            }));
        }
    }
    // Random sines (a draw per sub-env and episode, stepped in the lanes), one with phases
    // beyond the lanes' polynomial range, beside a fixed sine; names through `Name::Later`.
    for (cartpole, mode) in [(false, 0), (true, 1), (true, 0)] {
        let mut ops = vec![reset.clone()];
        ops.extend((0..8).map(|k| {
            let a = 0.8 - 0.2 * f64::from(k);
            if k % 2 == 0 {
                step(a)
            } else {
                step_into(a, None)
            }
        }));
        ops.extend([BatchOp::RoundTrip, step(0.2)]);
        out.push(Case::Batch(BatchCase {
            cartpole,
            envs: vec![
                SubEnvInput {
                    cfg: random_sine_config(0.1, 0.3, 0.5, 2.0, 0.0, 6.0),
                    seed: 3,
                },
                SubEnvInput {
                    cfg: random_sine_config(0.2, 0.2, 1.0, 1.0, 1e5, 2e5),
                    seed: 4,
                },
                SubEnvInput::default(),
            ],
            mode,
            max_episode_steps: Some(5),
            ops,
            copies: 20,
            ..BatchCase::default()
        }));
    }
    out.push(Case::Lqr(LqrCase {
        n: 1,
        m: 0,
        a: vec![F(0.0), F(1.0), F(-10.0), F(-2.0)],
        b: vec![F(0.0), F(1.0)],
        q: vec![F(3.0), F(3.0)],
        r: vec![F(1.0)],
        q_mode: 3,
        r_mode: 3,
        shapes: None,
    }));
    out
}

// ---------------------------------------------------------------------------
// Plants.

/// What the harness needs of a plant.
pub trait FuzzPlant<const N: usize>:
    SlidingPlant<N> + LanePlant<N> + Serialize + DeserializeOwned + fmt::Debug
{
    /// A valid configuration (the core's own tests use these).
    fn baseline() -> EnvConfig<Self, N>;
    /// Sets field `i` (0..4) directly.
    fn set_field(&mut self, i: usize, v: f64);
    /// Selects the alternative model, if the plant has one.
    fn set_alternative(&mut self);
}

impl FuzzPlant<2> for Pendulum {
    fn baseline() -> EnvConfig<Self, 2> {
        EnvConfig {
            nominal: Pendulum::default(),
            dt: 0.01,
            substeps: 10,
            integrator: Integrator::Rk4,
            disturbance: vec![],
            reference: vec![],
            max_input: 20.0,
            q: nalgebra::SMatrix::<f64, 2, 2>::identity() * 3.0,
            r: 1.0,
            param_ranges: vec![],
            init_low: SVector::from([-1.0, -1.0]),
            init_high: SVector::from([1.0, 1.0]),
            limits: SVector::from([f64::INFINITY, 50.0]),
            obs_high: SVector::from([std::f64::consts::PI, 100.0]),
            wrap_angle: Some(0),
            obs_noise_std: SVector::zeros(),
            fall_penalty: FallPenalty::RemainingHorizon,
            horizon_steps: 1000,
        }
    }

    fn set_field(&mut self, i: usize, v: f64) {
        match i {
            0 => self.g = v,
            1 => self.l = v,
            2 => self.m = v,
            _ => self.b = v,
        }
    }

    fn set_alternative(&mut self) {}
}

impl FuzzPlant<4> for CartPole {
    fn baseline() -> EnvConfig<Self, 4> {
        EnvConfig {
            nominal: CartPole::default(),
            dt: 0.01,
            substeps: 10,
            integrator: Integrator::Rk4,
            disturbance: vec![],
            reference: vec![],
            max_input: 50.0,
            q: nalgebra::SMatrix::<f64, 4, 4>::identity(),
            r: 1.0,
            param_ranges: vec![],
            init_low: SVector::from([-0.1; 4]),
            init_high: SVector::from([0.1; 4]),
            limits: SVector::from([10.0, 30.0, std::f64::consts::FRAC_PI_2, 30.0]),
            obs_high: SVector::from([20.0, 60.0, std::f64::consts::PI, 60.0]),
            wrap_angle: None,
            obs_noise_std: SVector::zeros(),
            fall_penalty: FallPenalty::RemainingHorizon,
            horizon_steps: 2000,
        }
    }

    fn set_field(&mut self, i: usize, v: f64) {
        match i {
            0 => self.g = v,
            1 => self.cart_mass = v,
            2 => self.pole_mass = v,
            _ => self.length = v,
        }
    }

    fn set_alternative(&mut self) {
        self.model = CartPoleModel::PointMass;
    }
}

/// A config whose only disturbance is a random sine with these ranges (amplitude, frequency,
/// phase), named through [`Name::Later`].
pub fn random_sine_config(a_lo: f64, a_hi: f64, w_lo: f64, w_hi: f64, p_lo: f64, p_hi: f64) -> ConfigInput {
    let later = |table: &[&str], name: &str| {
        let j = LATER_NAMES.iter().position(|n| *n == name).expect("a later name");
        Name::Later(u8::try_from(table.len() + j).expect("small tables"))
    };
    let keys = &LATER_NAMES[1..]; // the random sine's range keys, in its parameters' order
    let values = [a_lo, a_hi, w_lo, w_hi, p_lo, p_hi];
    ConfigInput {
        disturbance: vec![DistInput {
            kind: later(DIST_KINDS, "random_sine"),
            params: keys
                .iter()
                .zip(values)
                .map(|(k, v)| (later(KEYS, k), F(v)))
                .collect(),
        }],
        ..ConfigInput::default()
    }
}

fn params_of(v: &[(Name, F)]) -> Vec<(String, f64)> {
    v.iter().take(6).map(|(k, x)| (k.resolve(KEYS), x.0)).collect()
}

/// The config an input describes (not validated: that is `Env::new`'s job).
pub fn build_config<P: FuzzPlant<N>, const N: usize>(c: &ConfigInput) -> Result<EnvConfig<P, N>, Skip> {
    let mut cfg = P::baseline();
    for (i, v) in c.plant.fields.iter().enumerate() {
        if let Some(v) = v {
            cfg.nominal.set_field(i, v.0);
        }
    }
    if c.plant.point_mass {
        cfg.nominal.set_alternative();
    }
    for (name, v) in c.plant.set.iter().take(4) {
        let name = name.resolve(P::PARAM_NAMES);
        let before = cfg.nominal.clone();
        match cfg.nominal.set_param(&name, v.0) {
            Ok(()) => check!(
                cfg.nominal.param(&name).map(f64::to_bits) == Some(v.0.to_bits()),
                "plant-param",
                "set_param({name:?}, {:?}) accepted but param() gives {:?}",
                v.0,
                cfg.nominal.param(&name)
            ),
            Err(e) => {
                let _ = e.to_string();
                // Compare the encodings: a NaN field makes a plant unequal to itself.
                check!(
                    postcard::to_stdvec(&cfg.nominal).ok() == postcard::to_stdvec(&before).ok(),
                    "plant-param",
                    "a rejected set_param({name:?}, {:?}) changed the plant",
                    v.0
                );
            }
        }
    }
    if let Some(v) = c.dt {
        cfg.dt = v.0;
    }
    if let Some(s) = c.substeps {
        cfg.substeps = s;
    }
    if c.euler {
        cfg.integrator = Integrator::Euler;
    }
    for (i, d) in c.disturbance.iter().take(4).enumerate() {
        let kind = d.kind.resolve(DIST_KINDS);
        let params = params_of(&d.params);
        match DisturbanceSpec::from_params(&kind, &params, &format!("disturbance[{i}]")) {
            Ok(s) => {
                let again: Vec<(String, f64)> = s.params().iter().map(|(k, v)| (k.to_string(), *v)).collect();
                let back = DisturbanceSpec::from_params(s.kind(), &again, "d");
                check!(
                    back.as_ref() == Ok(&s),
                    "spec-roundtrip",
                    "disturbance {s:?}: from_params(kind(), params()) gave {back:?}"
                );
                cfg.disturbance.push(s);
            }
            Err(e) => {
                let _ = e.to_string();
            }
        }
    }
    for (i, r) in c.reference.iter().take(3).enumerate() {
        let kind = r.kind.resolve(REF_KINDS);
        let params = params_of(&r.params);
        let positions: Vec<usize> = match &r.positions {
            Some(p) => p.iter().take(4).map(|&x| usize::from(x)).collect(),
            None => P::POSITION_INDICES.to_vec(),
        };
        match ReferenceSpec::from_params(&kind, &params, &format!("reference[{i}]"), &positions) {
            Ok(s) => {
                let again: Vec<(String, f64)> = s.params().iter().map(|(k, v)| (k.to_string(), *v)).collect();
                let back = ReferenceSpec::from_params(s.kind(), &again, "r", &positions);
                check!(
                    back.as_ref() == Ok(&s),
                    "spec-roundtrip",
                    "reference {s:?}: from_params(kind(), params()) gave {back:?}"
                );
                cfg.reference.push(s);
            }
            Err(e) => {
                let _ = e.to_string();
            }
        }
    }
    if let Some(v) = c.max_input {
        cfg.max_input = v.0;
    }
    for (i, v) in c.q.diag.iter().enumerate().take(N) {
        if let Some(v) = v {
            cfg.q[(i, i)] = v.0;
        }
    }
    for &(i, j, v, sym) in c.q.off.iter().take(6) {
        let (i, j) = (usize::from(i) % N, usize::from(j) % N);
        cfg.q[(i, j)] = v.0;
        if sym {
            cfg.q[(j, i)] = v.0;
        }
    }
    if let Some(v) = c.r {
        cfg.r = v.0;
    }
    for (name, lo, hi) in c.param_ranges.iter().take(4) {
        cfg.param_ranges.push((name.resolve(P::PARAM_NAMES), lo.0, hi.0));
    }
    for i in 0..N {
        if let Some(v) = c.init_low[i] {
            cfg.init_low[i] = v.0;
        }
        if let Some(v) = c.init_high[i] {
            cfg.init_high[i] = v.0;
        }
        if let Some(v) = c.limits[i] {
            cfg.limits[i] = v.0;
        }
        if let Some(v) = c.obs_high[i] {
            cfg.obs_high[i] = v.0;
        }
    }
    match c.wrap_angle {
        None => {}
        Some(None) => cfg.wrap_angle = None,
        Some(Some(i)) => cfg.wrap_angle = Some(usize::from(i) % (N + 1)),
    }
    match c.fall_penalty {
        None => {}
        Some(None) => cfg.fall_penalty = FallPenalty::RemainingHorizon,
        Some(Some(p)) => cfg.fall_penalty = FallPenalty::Constant(p.0),
    }
    if let Some(h) = c.horizon_steps {
        cfg.horizon_steps = h;
    }
    Ok(cfg)
}

fn vec_of<const N: usize>(v: &[F; 4]) -> SVector<f64, N> {
    SVector::from_fn(|i, _| v[i].0)
}

fn all_finite<const N: usize>(v: &SVector<f64, N>) -> bool {
    v.iter().all(|x| x.is_finite())
}

// ---------------------------------------------------------------------------
// Env checks.

/// Spends `substeps` of the budget; false when it is used up.
fn spend(budget: &mut u64, substeps: u32) -> bool {
    let cost = u64::from(substeps.max(1));
    if *budget == WORK_BUDGET || *budget >= cost {
        *budget = budget.saturating_sub(cost);
        true
    } else {
        false
    }
}

fn check_obs<P: FuzzPlant<N>, const N: usize>(env: &Env<P, N>, x: &SVector<f64, N>, what: &str) -> R {
    let obs = env.observe(x);
    check!(
        obs.iter().all(|v| v.is_finite()),
        "obs-nonfinite",
        "{what}: observation {obs:?} of state {:?} is not finite (obs_high {:?})",
        x.as_slice(),
        env.config().obs_high.as_slice()
    );
    if *x == env.state() {
        // What the env returns: with measurement noise where the config has it.
        let noisy = env.observation();
        check!(
            noisy.iter().all(|v| v.is_finite()),
            "obs-nonfinite",
            "{what}: observation {noisy:?} (noise {:?}, std {:?}) is not finite",
            env.noise().as_slice(),
            env.config().obs_noise_std.as_slice()
        );
    }
    Ok(())
}

fn check_reward(reward: f64, what: &str, detail: &dyn Fn() -> String) -> R {
    check!(
        !reward.is_nan(),
        "reward-nan",
        "{what}: reward is NaN ({})",
        detail()
    );
    check!(
        reward.is_finite(),
        "reward-inf",
        "{what}: reward is {reward} ({})",
        detail()
    );
    Ok(())
}

/// The invariants of one `StepOutcome` (`prev`: the state before the step).
fn check_outcome<P: FuzzPlant<N>, const N: usize>(
    env: &Env<P, N>,
    out: &StepOutcome<N>,
    prev: &SVector<f64, N>,
    what: &str,
) -> R {
    let cfg = env.config();
    check!(
        all_finite(&out.state) || out.diverged,
        "state-nonfinite",
        "{what}: state {:?} is not finite and the step does not report `diverged`",
        out.state.as_slice()
    );
    check!(
        !out.diverged || out.state == *prev,
        "diverged-state",
        "{what}: a diverged step must keep the last finite state {:?}, got {:?}",
        prev.as_slice(),
        out.state.as_slice()
    );
    check!(
        !out.diverged || out.terminated,
        "flags",
        "{what}: diverged but not terminated"
    );
    check!(
        out.state == env.state() && out.t.to_bits() == env.time().to_bits(),
        "flags",
        "{what}: outcome state/time differ from env.state()/env.time()"
    );
    check!(
        out.u.is_finite() && out.u.abs() <= cfg.max_input,
        "input",
        "{what}: applied input {} outside ±max_input = {}",
        out.u,
        cfg.max_input
    );
    check_obs(env, &out.state, what)?;
    check_reward(out.reward, what, &|| {
        format!(
            "state {:?} -> {:?}, u {}, t {}, terminated {}, diverged {}, Q {:?}, R {}, dt {}, \
             fall_penalty {:?}, horizon {}, reference {:?}, obs_high {:?}",
            prev.as_slice(),
            out.state.as_slice(),
            out.u,
            out.t,
            out.terminated,
            out.diverged,
            cfg.q.as_slice(),
            cfg.r,
            cfg.dt,
            cfg.fall_penalty,
            cfg.horizon_steps,
            cfg.reference,
            cfg.obs_high.as_slice()
        )
    })?;
    Ok(())
}

/// `reset(state, bounds)`: succeeds exactly for valid arguments, and yields a
/// finite state.
fn do_reset<P: FuzzPlant<N>, const N: usize>(env: &mut Env<P, N>, r: &ResetInput) -> R {
    let state = r.state.as_ref().map(vec_of::<N>);
    let bounds = r.bounds.as_ref().map(|(l, h)| (vec_of::<N>(l), vec_of::<N>(h)));
    let valid = state.as_ref().is_none_or(all_finite)
        && bounds
            .as_ref()
            .is_none_or(|(l, h)| all_finite(l) && all_finite(h) && (0..N).all(|i| l[i] <= h[i]));
    let before = env.clone();
    match env.reset(state, bounds) {
        Ok(x) => {
            check!(
                valid,
                "reset",
                "reset({state:?}, {bounds:?}) accepted invalid arguments"
            );
            let (lo, hi) = bounds.unwrap_or((env.config().init_low, env.config().init_high));
            check!(
                all_finite(&x),
                "reset-state",
                "reset(state {:?}, bounds {:?}) returned the non-finite state {:?} (box [{:?}, {:?}])",
                state.map(|s| s.as_slice().to_vec()),
                bounds.map(|(l, h)| (l.as_slice().to_vec(), h.as_slice().to_vec())),
                x.as_slice(),
                lo.as_slice(),
                hi.as_slice()
            );
            check!(
                x == env.state() && env.steps() == 0,
                "reset",
                "reset state/steps inconsistent"
            );
            check_obs(env, &x, "reset")?;
        }
        Err(e) => {
            let _ = e.to_string();
            check!(
                !valid,
                "reset",
                "reset({state:?}, {bounds:?}) failed on valid arguments: {e}"
            );
            // A rejected reset leaves the env alone (compare the encodings: NaN != NaN).
            check!(
                env.to_bytes().ok() == before.to_bytes().ok(),
                "reset",
                "a rejected reset changed the env"
            );
        }
    }
    Ok(())
}

/// `to_bytes` / `from_bytes` round trip; both copies then step identically.
fn roundtrip<P: FuzzPlant<N>, const N: usize>(env: &mut Env<P, N>, budget: &mut u64) -> R {
    let bytes = match env.to_bytes() {
        Ok(b) => b,
        Err(e) => {
            check!(false, "roundtrip", "to_bytes failed: {e}");
            return Ok(());
        }
    };
    let mut back = match Env::<P, N>::from_bytes(&bytes) {
        Ok(b) => b,
        Err(e) => {
            check!(false, "roundtrip", "from_bytes(to_bytes()) failed: {e}");
            return Ok(());
        }
    };
    check!(
        back.to_bytes().ok().as_ref() == Some(&bytes),
        "roundtrip",
        "to_bytes(from_bytes(b)) != b"
    );
    #[allow(clippy::eq_op)] // NaN anywhere makes an env unequal to itself
    let comparable = *env == *env;
    check!(
        !comparable || back == *env,
        "roundtrip",
        "from_bytes(to_bytes(env)) != env:\n{env:?}\nvs\n{back:?}"
    );
    if spend(budget, env.config().substeps) {
        let a = env.step_input(0.25 * env.config().max_input);
        let b = back.step_input(0.25 * back.config().max_input);
        check!(
            format!("{a:?}") == format!("{b:?}") && env.to_bytes().ok() == back.to_bytes().ok(),
            "roundtrip",
            "a decoded env steps differently: {a:?} vs {b:?}"
        );
    }
    Ok(())
}

/// A horizon within `MAX_STEPS` is set; one beyond is refused, leaving the old one.
fn set_horizon<P: FuzzPlant<N>, const N: usize>(env: &mut Env<P, N>, steps: u64) -> R {
    let before = env.config().horizon_steps;
    let res = env.set_horizon_steps(steps);
    let ok = if steps <= oasmc::limits::MAX_STEPS {
        res.is_ok() && env.config().horizon_steps == steps
    } else {
        res.is_err() && env.config().horizon_steps == before
    };
    check!(ok, "horizon", "set_horizon_steps({steps}) gave {res:?}");
    Ok(())
}

fn env_op<P: FuzzPlant<N>, const N: usize>(env: &mut Env<P, N>, op: &EnvOp, budget: &mut u64) -> R {
    match op {
        EnvOp::Step(a) => {
            if !spend(budget, env.config().substeps) {
                return Ok(());
            }
            let prev = env.state();
            match env.step(a.0) {
                Ok(out) => {
                    check!(
                        a.0.is_finite(),
                        "step",
                        "step({:?}) accepted a non-finite action",
                        a.0
                    );
                    check_outcome(env, &out, &prev, &format!("step({:?})", a.0))?;
                }
                Err(e) => {
                    let _ = e.to_string();
                    check!(!a.0.is_finite(), "step", "step({:?}) failed: {e}", a.0);
                }
            }
        }
        EnvOp::StepInput(u) => {
            if !spend(budget, env.config().substeps) {
                return Ok(());
            }
            let prev = env.state();
            let out = env.step_input(u.0);
            check!(
                u.0.is_finite() || out.diverged,
                "flags",
                "step_input({:?}) must report diverged",
                u.0
            );
            check_outcome(env, &out, &prev, &format!("step_input({:?})", u.0))?;
        }
        EnvOp::Reset(r) => do_reset(env, r)?,
        EnvOp::Seed(s) => env.seed(*s),
        EnvOp::Horizon(h) => set_horizon(env, *h)?,
        EnvOp::RoundTrip => roundtrip(env, budget)?,
    }
    Ok(())
}

/// `Env::new` on the input's config: `None` when it is (rightly) rejected.
fn make_env<P: FuzzPlant<N>, const N: usize>(c: &ConfigInput, seed: u64) -> Result<Option<Env<P, N>>, Skip> {
    let cfg = build_config::<P, N>(c)?;
    match Env::new(cfg.clone(), seed) {
        Ok(env) => {
            check!(
                env.config() == &cfg && env.state() == SVector::<f64, N>::zeros() && env.steps() == 0,
                "new",
                "Env::new changed the config or did not start at the origin"
            );
            Ok(Some(env))
        }
        Err(e) => {
            let _ = e.to_string();
            check!(
                cfg.validate().is_err(),
                "new",
                "Env::new failed but validate() passes: {e}"
            );
            Ok(None)
        }
    }
}

pub fn run_env<P: FuzzPlant<N>, const N: usize>(c: &EnvCase) -> R {
    let Some(mut env) = make_env::<P, N>(&c.cfg, c.seed)? else {
        return Ok(());
    };
    let mut budget = WORK_BUDGET;
    do_reset(&mut env, &c.reset)?;
    for op in c.ops.iter().take(MAX_OPS) {
        env_op(&mut env, op, &mut budget)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// Batch.

fn check_substep<P: FuzzPlant<N>, const N: usize>(
    b: &BatchEnv<P, N>,
    i: usize,
    s: &SubStep<N>,
    prev_done: bool,
) -> R {
    let what = format!("batch sub-env {i}");
    check!(
        s.obs.iter().all(|v| v.is_finite()),
        "obs-nonfinite",
        "{what}: observation {:?} is not finite (state {:?})",
        s.obs,
        b.state(i).as_ref().map(|x| x.as_slice())
    );
    check_reward(s.reward, &what, &|| format!("{s:?}"))?;
    let mode = b.mode();
    if mode == AutoresetMode::NextStep && prev_done {
        check!(
            s.was_reset && s.reward == 0.0 && !s.terminated && !s.truncated,
            "batch",
            "{what}: NextStep after a finished episode must be a reset step: {s:?}"
        );
    } else {
        check!(!s.was_reset, "batch", "{what}: unexpected reset step {s:?}");
    }
    check!(
        !s.truncated || b.max_episode_steps().is_some(),
        "batch",
        "{what}: truncated without a time limit"
    );
    check!(
        !s.diverged || s.terminated || mode == AutoresetMode::SameStep,
        "batch",
        "{what}: diverged but not terminated"
    );
    if let Some(f) = &s.final_step {
        check!(
            f.obs.iter().all(|v| v.is_finite()),
            "obs-nonfinite",
            "{what}: final observation {:?} is not finite",
            f.obs
        );
    }
    let ended = s.terminated || s.truncated;
    match mode {
        AutoresetMode::SameStep => {
            check!(
                s.final_step.is_some() == ended && !b.done()[i],
                "batch",
                "{what}: SameStep must report the final step exactly when the episode ends: {s:?}"
            );
        }
        _ => {
            check!(
                s.final_step.is_none() && b.done()[i] == ended,
                "batch",
                "{what}: done flag {} inconsistent with {s:?}",
                b.done()[i]
            );
        }
    }
    Ok(())
}

fn batch_roundtrip<P: FuzzPlant<N>, const N: usize>(b: &mut BatchEnv<P, N>, budget: &mut u64) -> R {
    let bytes = match postcard::to_stdvec(&*b) {
        Ok(v) => v,
        Err(e) => {
            check!(false, "roundtrip", "postcard::to_stdvec(batch) failed: {e}");
            return Ok(());
        }
    };
    let mut back: BatchEnv<P, N> = match postcard::from_bytes(&bytes) {
        Ok(v) => v,
        Err(e) => {
            check!(false, "roundtrip", "postcard::from_bytes(batch) failed: {e}");
            return Ok(());
        }
    };
    check!(
        postcard::to_stdvec(&back).ok().as_ref() == Some(&bytes),
        "roundtrip",
        "batch encoding does not round-trip"
    );
    check!(
        back.done() == b.done() && back.mode() == b.mode() && back.len() == b.len(),
        "roundtrip",
        "decoded batch differs"
    );
    let threads = back.threads();
    check!(
        back.set_threads(threads).is_ok(),
        "roundtrip",
        "set_threads({threads}) failed on a decoded batch"
    );
    let n = b.len();
    let cost: u64 = b.envs().iter().map(|e| u64::from(e.config().substeps)).sum();
    if *budget >= cost && !(b.mode() == AutoresetMode::Disabled && b.done().iter().any(|&d| d)) {
        *budget -= cost;
        let acts = vec![0.5; n];
        let x = b.step(&acts).map(|s| format!("{s:?}"));
        let y = back.step(&acts).map(|s| format!("{s:?}"));
        check!(
            x.is_ok() && x == y,
            "roundtrip",
            "a decoded batch steps differently: {x:?} vs {y:?}"
        );
    }
    Ok(())
}

/// The batch as a twin whose sub-envs step one by one (the scalar path): a
/// postcard copy, since decoding gives every sub-env its own configuration and
/// a batch steps in SIMD lanes only runs of sub-envs that share one.
fn scalar_twin<P: FuzzPlant<N>, const N: usize>(b: &BatchEnv<P, N>) -> Result<BatchEnv<P, N>, Skip> {
    let twin = postcard::to_stdvec(b)
        .ok()
        .and_then(|bytes| postcard::from_bytes::<BatchEnv<P, N>>(&bytes).ok());
    let Some(mut twin) = twin else {
        check!(false, "roundtrip", "a batch does not survive a postcard copy");
        unreachable!()
    };
    check!(
        twin.set_threads(1).is_ok(),
        "roundtrip",
        "set_threads(1) failed on a decoded batch"
    );
    Ok(twin)
}

/// After a step of `b` and of its [`scalar_twin`] `twin`: the whole state
/// (every sub-env's state, RNG streams, counters, done flags) is the same.
fn check_same_state<P: FuzzPlant<N>, const N: usize>(
    b: &mut BatchEnv<P, N>,
    twin: &mut BatchEnv<P, N>,
    what: &str,
) -> R {
    // (The twin stepped on one thread; the thread count is part of the encoding.)
    check!(
        twin.set_threads(b.threads()).is_ok(),
        "roundtrip",
        "set_threads failed on a decoded batch"
    );
    let (x, y) = (postcard::to_stdvec(&*b).ok(), postcard::to_stdvec(&*twin).ok());
    let (be, te) = (b.envs(), twin.envs());
    let differs = |i: &usize| postcard::to_stdvec(&be[*i]).ok() != postcard::to_stdvec(&te[*i]).ok();
    check!(
        x.is_some() && x == y,
        "lanes",
        "{what}: the batch's state differs from its sub-envs stepped one by one ({} sub-envs; first differing sub-env {:?}):\n{:?}\nvs\n{:?}",
        be.len(),
        (0..be.len()).find(differs),
        (0..be.len()).find(differs).map(|i| &be[i]),
        (0..be.len()).find(differs).map(|i| &te[i])
    );
    Ok(())
}

/// `b.step(acts)`, checked bit for bit (observations, rewards, flags, info,
/// final steps, the state after) against the same step of its scalar twin.
fn step_against_twin<P: FuzzPlant<N>, const N: usize>(
    b: &mut BatchEnv<P, N>,
    acts: &[f64],
) -> Result<oasmc::Result<Vec<SubStep<N>>>, Skip> {
    let mut twin = scalar_twin(b)?;
    let want = twin.step(acts).map(|s| format!("{s:?}"));
    let got = b.step(acts).map(|s| format!("{s:?}"));
    match (&got, &want) {
        (Ok(g), Ok(w)) => check!(
            g == w,
            "lanes",
            "step of {} sub-envs differs from the sub-envs stepped one by one:\n{g}\nvs\n{w}",
            b.len()
        ),
        _ => check!(
            got.is_err() && want.is_err(),
            "lanes",
            "step of the batch and of its twin: {got:?} vs {want:?}"
        ),
    }
    check_same_state(b, &mut twin, "step")?;
    Ok(got.map(|_| b.last_step().to_substeps()))
}

/// The values of a buffer that the core wrote.
fn written<T: Copy>(v: &[MaybeUninit<T>]) -> Vec<T> {
    // SAFETY: every element was initialized by `filled` before the step (and
    // the step writes only `MaybeUninit::new`), so each is initialized.
    v.iter().map(|x| unsafe { x.assume_init() }).collect()
}

/// A buffer of `len` elements, each `fill` (initialized: `written` reads it).
fn filled<T: Copy>(len: usize, fill: T) -> Vec<MaybeUninit<T>> {
    vec![MaybeUninit::new(fill); len]
}

/// `b.step_into(acts, buffers)` (buffer `bad` one element too long), checked
/// bit for bit against `step` of its scalar twin: the caller's buffers hold
/// the main rows, `last_step` the rest. A rejected call moves nothing.
fn step_into_against_twin<P: FuzzPlant<N>, const N: usize>(
    b: &mut BatchEnv<P, N>,
    acts: &[f64],
    bad: Option<usize>,
) -> Result<oasmc::Result<Vec<SubStep<N>>>, Skip> {
    let n = b.len();
    let len = |k: usize, want: usize| want + usize::from(bad == Some(k));
    // Filled with what a step never writes there (NaN, true): a row the core
    // failed to write shows against the twin.
    let mut obs = filled(len(0, n * N), f32::NAN);
    let mut reward = filled(len(1, n), f64::NAN);
    let mut terminated = filled(len(2, n), true);
    let mut truncated = filled(len(3, n), true);
    let mut t = filled(len(4, n), f64::NAN);
    let mut u = filled(len(5, n), f64::NAN);
    let mut d = filled(len(6, n), f64::NAN);
    let mut diverged = filled(len(7, n), true);
    let mut twin = scalar_twin(b)?;
    let before = postcard::to_stdvec(&*b).ok();
    let want = twin.step(acts).cloned();
    let res = b.step_into(
        acts,
        StepOut {
            obs: &mut obs,
            reward: &mut reward,
            terminated: &mut terminated,
            truncated: &mut truncated,
            t: &mut t,
            u: &mut u,
            d: &mut d,
            diverged: &mut diverged,
        },
    );
    let got = res.map(|()| StepBuffers {
        obs: written(&obs),
        reward: written(&reward),
        terminated: written(&terminated),
        truncated: written(&truncated),
        t: written(&t),
        u: written(&u),
        d: written(&d),
        diverged: written(&diverged),
        ..b.last_step().clone()
    });
    match (&got, &want) {
        (Ok(g), Ok(w)) => check!(
            format!("{g:?}") == format!("{w:?}"),
            "lanes",
            "step_into of {n} sub-envs differs from the sub-envs stepped one by one:\n{g:?}\nvs\n{w:?}"
        ),
        (Err(_), _) => check!(
            postcard::to_stdvec(&*b).ok() == before,
            "batch",
            "a rejected step_into moved the batch"
        ),
        (Ok(_), Err(e)) => check!(false, "lanes", "step_into succeeded where step fails: {e}"),
    }
    if got.is_ok() {
        check_same_state(b, &mut twin, "step_into")?;
    }
    Ok(got.map(|g| g.to_substeps()))
}

pub fn run_batch<P: FuzzPlant<N>, const N: usize>(c: &BatchCase) -> R {
    let mut envs = Vec::new();
    let copies = 1 + usize::from(c.copies) % MAX_COPIES;
    for (k, s) in c.envs.iter().take(MAX_ENVS).enumerate() {
        let cfg = if c.same_config { &c.envs[0].cfg } else { &s.cfg };
        for j in 0..copies {
            if let Some(e) = make_env::<P, N>(cfg, s.seed.wrapping_add((k + j * MAX_ENVS) as u64))? {
                envs.push(e);
            }
        }
    }
    let mode = match c.mode % 3 {
        0 => AutoresetMode::NextStep,
        1 => AutoresetMode::SameStep,
        _ => AutoresetMode::Disabled,
    };
    check!(
        AutoresetMode::parse(mode.name()) == Ok(mode),
        "batch",
        "AutoresetMode name/parse mismatch"
    );
    let limit = c.max_episode_steps.map(u64::from);
    let n = envs.len();
    let mut b = match BatchEnv::new(envs, mode, limit).map(BatchEnv::with_lanes) {
        Ok(b) => {
            check!(
                n >= 1 && limit != Some(0),
                "batch",
                "BatchEnv::new accepted {n} envs, limit {limit:?}"
            );
            b
        }
        Err(e) => {
            let _ = e.to_string();
            check!(n == 0 || limit == Some(0), "batch", "BatchEnv::new failed: {e}");
            return Ok(());
        }
    };
    if let Some(t) = c.threads {
        let t = 1 + usize::from(t % 3);
        check!(b.set_threads(t).is_ok(), "batch", "set_threads({t}) failed");
    }
    // Twice: the batch and its twin that steps every sub-env on its own.
    let cost: u64 = 2 * b
        .envs()
        .iter()
        .map(|e| u64::from(e.config().substeps))
        .sum::<u64>();
    let mut budget = WORK_BUDGET;
    // Sub-env indices of `Seed` / `Horizon` (one past the end: no such sub-env).
    let n_ops = n.max(MAX_ENVS) + 1;
    for op in c.ops.iter().take(MAX_OPS) {
        match op {
            BatchOp::Step { actions, len } | BatchOp::StepInto { actions, len, .. } => {
                if budget < cost {
                    continue;
                }
                budget -= cost;
                let len = len.map_or(n, |l| usize::from(l) % (MAX_ENVS + 2));
                let acts: Vec<f64> = (0..len).map(|i| actions[i % 4].0).collect();
                let bad_buffer = match op {
                    BatchOp::StepInto { bad_buffer, .. } => Some(bad_buffer.map(|k| usize::from(k) % 8)),
                    _ => None,
                };
                let prev_done = b.done().to_vec();
                let expect_ok = len == n
                    && acts.iter().all(|a| a.is_finite())
                    && !(mode == AutoresetMode::Disabled && prev_done.iter().any(|&d| d))
                    && !matches!(bad_buffer, Some(Some(_)));
                let res = match bad_buffer {
                    None => step_against_twin(&mut b, &acts)?,
                    Some(bad) => step_into_against_twin(&mut b, &acts, bad)?,
                };
                match res {
                    Ok(steps) => {
                        check!(expect_ok, "batch", "step({acts:?}) accepted invalid actions");
                        check!(
                            steps.len() == n,
                            "batch",
                            "step returned {} sub-steps",
                            steps.len()
                        );
                        for (i, s) in steps.iter().enumerate() {
                            check_substep(&b, i, s, prev_done[i])?;
                        }
                    }
                    Err(e) => {
                        let _ = e.to_string();
                        check!(!expect_ok, "batch", "step({acts:?}) failed: {e}");
                        check!(
                            b.done() == prev_done.as_slice(),
                            "batch",
                            "a rejected step moved the batch"
                        );
                    }
                }
            }
            BatchOp::Reset { mask, states, len } => {
                let len = len.map_or(n, |l| usize::from(l) % (MAX_ENVS + 2));
                let mask_v: Option<Vec<bool>> = mask.map(|m| (0..len).map(|i| m[i % 4]).collect());
                let states_v: Option<Vec<SVector<f64, N>>> =
                    states.map(|s| (0..len).map(|i| vec_of::<N>(&s[i % 4])).collect());
                let expect_ok = mask_v.as_ref().is_none_or(|m| m.len() == n)
                    && states_v.as_ref().is_none_or(|s| {
                        s.len() == n
                            && s.iter()
                                .enumerate()
                                .all(|(i, x)| mask_v.as_ref().is_some_and(|m| !m[i]) || all_finite(x))
                    });
                match b.reset(mask_v.as_deref(), states_v.as_deref()) {
                    Ok(out) => {
                        check!(expect_ok, "batch", "reset accepted invalid arguments");
                        for (i, s) in out.iter().enumerate() {
                            let on = mask_v.as_ref().is_none_or(|m| m[i]);
                            check!(
                                s.is_some() == on,
                                "batch",
                                "reset result {i} does not follow the mask"
                            );
                            if let Some(s) = s {
                                let x = b.state(i).unwrap_or_else(nalgebra::SVector::zeros);
                                check!(
                                    all_finite(&x),
                                    "reset-state",
                                    "batch reset of sub-env {i} gave the non-finite state {:?}",
                                    x.as_slice()
                                );
                                check!(
                                    s.obs.iter().all(|v| v.is_finite()),
                                    "obs-nonfinite",
                                    "batch reset of sub-env {i}: observation {:?} (state {:?})",
                                    s.obs,
                                    x.as_slice()
                                );
                                check!(!b.done()[i], "batch", "a reset sub-env is still done");
                            }
                        }
                    }
                    Err(e) => {
                        let _ = e.to_string();
                        check!(!expect_ok, "batch", "reset failed on valid arguments: {e}");
                    }
                }
            }
            BatchOp::Seed { env, seed } => {
                b.seed(usize::from(*env) % n_ops, *seed);
            }
            BatchOp::Horizon { env, steps } => {
                if let Some(r) = b.update_env(usize::from(*env) % n_ops, |e| set_horizon(e, *steps)) {
                    r?;
                }
            }
            BatchOp::RoundTrip => batch_roundtrip(&mut b, &mut budget)?,
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// Controllers.

fn ctrl_params(p: &CtrlParamsInput) -> ControllerParams {
    let f = |v: &Option<F>| v.map(|x| x.0);
    ControllerParams {
        lam: p.lam.as_ref().map(|v| v.iter().take(4).map(|x| x.0).collect()),
        switching: p.switching.map(|s| match s % 3 {
            0 => Switching::Sign,
            1 => Switching::Sat,
            _ => Switching::Tanh,
        }),
        equivalent: if p.linear {
            Equivalent::Linear
        } else {
            Equivalent::Nonlinear
        },
        k1: f(&p.k1),
        phi: f(&p.phi),
        psi1: f(&p.psi1),
        psi2: f(&p.psi2),
        mode: if p.paper {
            AdaptationMode::Paper
        } else {
            AdaptationMode::Corrected
        },
        k1_min: f(&p.k1_min),
        k1_max: f(&p.k1_max),
        phi_min: f(&p.phi_min),
        phi_max: f(&p.phi_max),
        known_disturbance: p.known_disturbance,
        q: p.q.as_ref().map(|v| v.iter().take(17).map(|x| x.0).collect()),
        r: f(&p.r),
        gain: p.gain.as_ref().map(|v| v.iter().take(5).map(|x| x.0).collect()),
        discrete: p.discrete,
    }
}

/// Whether the zero-order-hold discretization `exp([[A, B], [0, 0]]·dt)` of
/// the nominal linearization (`Controller::new` with `discrete: true`) is in
/// the range where nalgebra's `exp` never returns: its norm estimates overflow
/// to +inf and it squares `inf as u64 = u64::MAX` times. Used only to step
/// around that known hang while fuzzing (`OASMC_FUZZ_IGNORE=zoh-hang`).
fn zoh_overflows<P: FuzzPlant<N>, const N: usize>(env: &Env<P, N>) -> bool {
    let cfg = env.config();
    let (a, b) = cfg.nominal.linearize(&SVector::<f64, N>::zeros(), 0.0);
    let size = (a.norm() + b.norm()) * cfg.dt;
    !(size.is_finite() && size < 1e30)
}

/// After one `control` call with finite `(t, x)`.
fn check_control<P: FuzzPlant<N>, const N: usize>(
    c: &Controller<P, N>,
    st: &ControllerState,
    prev: &ControllerState,
    u: f64,
    finite_input: bool,
) -> R {
    let a = c.action(u);
    check!(
        a.is_finite() && (-1.0..=1.0).contains(&a),
        "ctrl-action",
        "action({u}) = {a}"
    );
    check!(
        st.steps == prev.steps + 1,
        "ctrl-state",
        "the step counter did not advance"
    );
    let p = c.params();
    let prev_ok = prev.k1.is_finite() && prev.phi.is_finite();
    if p.kind == ControllerKind::Oasmc && finite_input && prev_ok {
        match p.mode {
            AdaptationMode::Corrected => check!(
                st.k1 >= p.k1_min && st.k1 <= p.k1_max && st.phi >= p.phi_min && st.phi <= p.phi_max,
                "ctrl-bounds",
                "corrected OASMC left its bounds: k1 {} (in [{}, {}]), phi {} (in [{}, {}]), from \
                 k1 {}, phi {}; s = {}, diagnostics {:?}, params {:?}",
                st.k1,
                p.k1_min,
                p.k1_max,
                st.phi,
                p.phi_min,
                p.phi_max,
                prev.k1,
                prev.phi,
                st.last.s,
                st.last,
                p
            ),
            AdaptationMode::Paper => check!(
                st.phi >= 0.0 && (!st.phi_collapsed || st.phi == 0.0) && !st.phi.is_nan(),
                "ctrl-bounds",
                "paper OASMC: phi {} collapsed {}",
                st.phi,
                st.phi_collapsed
            ),
        }
    } else if p.kind != ControllerKind::Oasmc {
        check!(
            st.k1 == prev.k1 && st.phi == prev.phi,
            "ctrl-state",
            "a non-adaptive controller changed k1/phi"
        );
    }
    Ok(())
}

pub fn run_controller<P: FuzzPlant<N>, const N: usize>(c: &CtrlCase) -> R {
    let Some(mut env) = make_env::<P, N>(&c.cfg, c.seed)? else {
        return Ok(());
    };
    do_reset(&mut env, &c.reset)?;
    let kind = match c.kind % 5 {
        0 => ControllerKind::Lqr,
        1 => ControllerKind::Smc,
        2 => ControllerKind::Osmc,
        3 => ControllerKind::Oasmc,
        _ => ControllerKind::Zero,
    };
    check!(
        ControllerKind::parse(kind.name()) == Ok(kind),
        "ctrl-state",
        "ControllerKind name/parse mismatch"
    );
    let params = ctrl_params(&c.params);
    if params.discrete && ignored("zoh-hang") && zoh_overflows(&env) {
        return Err(Skip);
    }
    let ctrl = match Controller::new(kind, &params, &env) {
        Ok(ctrl) => ctrl,
        Err(e) => {
            let _ = e.to_string();
            return Ok(());
        }
    };
    let mut st = ctrl.initial_state();
    check!(
        st.k1 == ctrl.params().k1 && st.phi == ctrl.params().phi && st.steps == 0,
        "ctrl-state",
        "initial_state does not match the resolved parameters"
    );
    let substeps = env.config().substeps;
    let mut budget = WORK_BUDGET;
    for op in c.ops.iter().take(MAX_OPS) {
        match op {
            CtrlOp::Control { t, x } => {
                let x = vec_of::<N>(x);
                let prev = st;
                let u = ctrl.control(&mut st, t.0, &x);
                check_control(&ctrl, &st, &prev, u, t.0.is_finite() && all_finite(&x))?;
            }
            CtrlOp::ControlStep { x } => {
                let x = vec_of::<N>(x);
                let prev = st;
                let u = ctrl.control_step(&mut st, &x);
                let t = prev.steps as f64 * ctrl.dt();
                check_control(&ctrl, &st, &prev, u, t.is_finite() && all_finite(&x))?;
            }
            CtrlOp::Closed { steps } => {
                for _ in 0..(steps % 32) {
                    if !spend(&mut budget, substeps) {
                        break;
                    }
                    let x = env.state();
                    let prev = st;
                    let u = ctrl.control_step(&mut st, &x);
                    check_control(&ctrl, &st, &prev, u, all_finite(&x))?;
                    let out = env.step_input(u);
                    check_outcome(&env, &out, &x, &format!("closed loop, u = {u}"))?;
                }
            }
            CtrlOp::ClosedAction { steps } => {
                for _ in 0..(steps % 32) {
                    if !spend(&mut budget, substeps) {
                        break;
                    }
                    let x = env.state();
                    let prev = st;
                    let u = ctrl.control_step(&mut st, &x);
                    check_control(&ctrl, &st, &prev, u, all_finite(&x))?;
                    let a = f64::from(ctrl.action(u));
                    match env.step(a) {
                        Ok(out) => check_outcome(&env, &out, &x, &format!("closed loop, action {a}"))?,
                        Err(e) => check!(false, "step", "step(action({u}) = {a}) failed: {e}"),
                    }
                }
            }
            CtrlOp::Rollout { steps } => {
                let steps = usize::from(steps % 32);
                let cost = steps as u64 * u64::from(substeps);
                if budget < cost {
                    continue;
                }
                budget -= cost;
                let x0 = env.state();
                let tr = match oasmc::rollout::rollout(&mut env, &ctrl, &mut st, steps) {
                    Ok(tr) => tr,
                    Err(e) => {
                        // A law that is not finite is refused at its step, never sent as 0.
                        let m = e.to_string();
                        check!(
                            m.contains("the observation at rollout step")
                                && m.contains("non-finite control law"),
                            "rollout",
                            "rollout error does not name the step and the law: {m}"
                        );
                        continue;
                    }
                };
                let k = tr.steps();
                check!(
                    tr.t.len() == k + 1
                        && tr.x.len() == k + 1
                        && tr.reward.len() == k
                        && tr.action.len() == k
                        && tr.diag.len() == k
                        && k <= steps
                        && (k == steps || tr.terminated)
                        && tr.x[0] == x0,
                    "rollout",
                    "inconsistent trajectory: {k} steps of {steps}, terminated {}",
                    tr.terminated
                );
                for (i, r) in tr.reward.iter().enumerate() {
                    check_reward(*r, &format!("rollout step {i}"), &|| {
                        format!(
                            "x {:?} -> {:?}, u {}",
                            tr.x[i].as_slice(),
                            tr.x[i + 1].as_slice(),
                            tr.u[i]
                        )
                    })?;
                }
                for (i, x) in tr.x.iter().enumerate() {
                    check!(
                        all_finite(x) || !all_finite(&x0),
                        "state-nonfinite",
                        "rollout state {i} = {:?}",
                        x.as_slice()
                    );
                    check_obs(&env, x, &format!("rollout state {i}"))?;
                }
                for a in &tr.action {
                    check!(
                        a.is_finite() && (-1.0..=1.0).contains(a),
                        "ctrl-action",
                        "rollout action {a}"
                    );
                }
            }
            CtrlOp::Surface { t, x } => {
                let _ = ctrl.surface(t.0, &vec_of::<N>(x));
            }
            CtrlOp::Restart => st = ctrl.initial_state(),
            CtrlOp::ResetEnv(r) => do_reset(&mut env, r)?,
            CtrlOp::ClosedLoopMatrix => {
                let _ = ctrl.closed_loop_matrix();
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// LQR.

fn matrix(rows: usize, cols: usize, v: &[F]) -> DMatrix<f64> {
    let v: Vec<f64> = v.iter().take(32).map(|x| x.0).collect();
    if v.is_empty() {
        return DMatrix::zeros(rows, cols);
    }
    DMatrix::from_fn(rows, cols, |i, j| v[(i * cols + j) % v.len()])
}

fn shaped(x: DMatrix<f64>, mode: u8) -> DMatrix<f64> {
    if !x.is_square() {
        return x;
    }
    match mode % 4 {
        0 => x,
        1 => (&x + x.transpose()) * 0.5,
        2 => &x * x.transpose(),
        _ => DMatrix::from_diagonal(&x.diagonal().map(f64::abs)),
    }
}

/// `x` as a row-major list of rows, for messages (full precision).
fn rows(x: &DMatrix<f64>) -> Vec<Vec<f64>> {
    x.row_iter().map(|r| r.iter().copied().collect()).collect()
}

fn fro(x: &DMatrix<f64>) -> f64 {
    x.norm()
}

/// `x⁻¹` by LU of `x / max|x|` (an explicit 2×2 inverse through the
/// determinant overflows for entries beyond ~1e154).
fn inverse(x: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let s = x.amax();
    if !(s.is_finite() && s > 0.0) {
        return None;
    }
    (x / s).lu().try_inverse().map(|i| i / s)
}

/// The relative residual of `p` recomputed here (module docs' definition), if computable.
fn residual(
    discrete: bool,
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Option<f64> {
    let (f, den) = if discrete {
        let s = inverse(&(r + b.transpose() * p * b))?;
        let apb = a.transpose() * p * b;
        let corr = &apb * s * apb.transpose();
        let apa = a.transpose() * p * a;
        (&apa - p - &corr + q, fro(&apa) + fro(p) + fro(&corr) + fro(q))
    } else {
        let rinv = inverse(r)?;
        let ap = a.transpose() * p;
        let pa = p * a;
        let pgp = p * b * rinv * b.transpose() * p;
        (&ap + &pa - &pgp + q, fro(&ap) + fro(&pa) + fro(&pgp) + fro(q))
    };
    let num = fro(&f);
    if !(num.is_finite() && den.is_finite()) {
        return None;
    }
    Some(if den == 0.0 { 0.0 } else { num / den })
}

/// The 2-norm condition number of `x`, if its SVD converges.
fn condition(x: &DMatrix<f64>) -> Option<f64> {
    if !x.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = nalgebra::SVD::try_new(x.clone(), false, false, f64::EPSILON, 1000)?;
    let s = &svd.singular_values;
    let (max, min) = (s.max(), s.min());
    Some(if min > 0.0 { max / min } else { f64::INFINITY })
}

/// The largest real part (continuous) or modulus (discrete) of the eigenvalues of `m`.
fn spectral_abscissa(m: &DMatrix<f64>, discrete: bool) -> Option<f64> {
    let schur = nalgebra::Schur::try_new(m.clone(), f64::EPSILON, 10_000)?;
    let eig = schur.complex_eigenvalues();
    eig.iter()
        .map(|l| if discrete { l.norm() } else { l.re })
        .reduce(f64::max)
}

fn check_riccati(
    discrete: bool,
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    res: &Result<lqr::RiccatiSolution, oasmc::error::Error>,
) -> R {
    let name = if discrete { "solve_dare" } else { "solve_care" };
    let sol = match res {
        Ok(s) => s,
        Err(e) => {
            let _ = e.to_string();
            return Ok(());
        }
    };
    let (n, m) = (a.nrows(), b.ncols());
    let ctx = || {
        format!(
            "A = {:?}, B = {:?}, Q = {:?}, R = {:?}, P = {:?}, K = {:?} (row-major)",
            rows(a),
            rows(b),
            rows(q),
            rows(r),
            rows(&sol.p),
            rows(&sol.k)
        )
    };
    check!(
        sol.p.shape() == (n, n) && sol.k.shape() == (m, n),
        "lqr-result",
        "{name}: shapes P {:?}, K {:?}; {}",
        sol.p.shape(),
        sol.k.shape(),
        ctx()
    );
    check!(
        sol.p.iter().all(|v| v.is_finite()) && sol.k.iter().all(|v| v.is_finite()),
        "lqr-result",
        "{name}: non-finite solution; {}",
        ctx()
    );
    check!(
        sol.residual.is_finite() && sol.residual <= 1e-8,
        "lqr-result",
        "{name}: accepted with residual {}; {}",
        sol.residual,
        ctx()
    );
    // Recomputing the residual needs an accurate inverse of R (CARE) or
    // R + B'PB (DARE): only check where that matrix is well conditioned.
    let inverted = if discrete {
        r + b.transpose() * &sol.p * b
    } else {
        r.clone()
    };
    let well_conditioned = condition(&inverted).is_some_and(|c| c <= 1e6);
    if let Some(rel) = residual(discrete, a, b, q, r, &sol.p).filter(|_| well_conditioned) {
        check!(
            rel <= 1e-6,
            "lqr-wrong",
            "{name}: recomputed relative residual {rel:e} (reported {:e}); {}",
            sol.residual,
            ctx()
        );
    }
    let acl = a - b * &sol.k;
    let scale = fro(&acl);
    if scale.is_finite() {
        if let Some(x) = spectral_abscissa(&acl, discrete) {
            // Eigenvalues of a non-normal matrix are only known to about
            // ε^(1/n)·‖A − BK‖ in floating point: only a gross instability counts.
            let tol = 10.0 * f64::EPSILON.powf(1.0 / n as f64) * scale;
            let ok = if discrete { x < 1.0 + tol } else { x < tol };
            check!(
                ok,
                "lqr-unstable",
                "{name}: closed loop A - BK not stable ({} {x:e}); {}",
                if discrete { "spectral radius" } else { "max Re" },
                ctx()
            );
        }
    }
    Ok(())
}

pub fn run_lqr(c: &LqrCase) -> R {
    let n = 1 + usize::from(c.n % 4);
    let m = 1 + usize::from(c.m % 2);
    let dims = match c.shapes {
        Some(s) => s.map(|d| usize::from(d % 6)),
        None => [n, n, n, m, n, n, m, m],
    };
    let a = matrix(dims[0], dims[1], &c.a);
    let b = matrix(dims[2], dims[3], &c.b);
    // Known: the PBH diagnosis panics inside nalgebra's SVD when huge entries overflow.
    if ignored("lqr-huge") && a.iter().chain(b.iter()).any(|v| v.abs() > 1e150) {
        return Err(Skip);
    }
    let q = shaped(matrix(dims[4], dims[5], &c.q), c.q_mode);
    let r = shaped(matrix(dims[6], dims[7], &c.r), c.r_mode);
    let care = lqr::solve_care(&a, &b, &q, &r);
    check_riccati(false, &a, &b, &q, &r, &care)?;
    let dare = lqr::solve_dare(&a, &b, &q, &r);
    check_riccati(true, &a, &b, &q, &r, &dare)?;
    // The gain functions are the solvers' K (the solvers are deterministic).
    let k = lqr::lqr_gain(&a, &b, &q, &r);
    check!(
        format!("{:?}", k.as_ref().map(|k| k.as_slice().to_vec()))
            == format!("{:?}", care.as_ref().map(|s| s.k.as_slice().to_vec())),
        "lqr-result",
        "lqr_gain differs from solve_care().k"
    );
    let k = lqr::dlqr_gain(&a, &b, &q, &r);
    check!(
        format!("{:?}", k.as_ref().map(|k| k.as_slice().to_vec()))
            == format!("{:?}", dare.as_ref().map(|s| s.k.as_slice().to_vec())),
        "lqr-result",
        "dlqr_gain differs from solve_dare().k"
    );
    Ok(())
}

// ---------------------------------------------------------------------------
// Decoding stored state (what Python's pickle support feeds back in).

fn run_decoded_env<P: FuzzPlant<N>, const N: usize>(bytes: &[u8]) -> R {
    let Ok(mut env) = Env::<P, N>::from_bytes(bytes) else {
        return Ok(());
    };
    // Known: a decoded step counter near u64::MAX overflows in `step_input`.
    if ignored("step-counter") && env.steps() > u64::MAX / 2 {
        return Err(Skip);
    }
    // `from_bytes` re-validates: what it accepts must behave like a real env.
    let x = env.state();
    check!(
        all_finite(&x),
        "from-bytes",
        "Env::from_bytes accepted the non-finite state {:?}",
        x.as_slice()
    );
    check!(
        env.plant().validate().is_ok(),
        "from-bytes",
        "Env::from_bytes accepted an invalid plant {:?}",
        env.plant()
    );
    check_obs(&env, &x, "decoded env")?;
    let mut budget = WORK_BUDGET;
    let ops = [
        EnvOp::Step(F(0.5)),
        EnvOp::StepInput(F(-1e300)),
        EnvOp::RoundTrip,
        EnvOp::Reset(ResetInput::default()),
        EnvOp::Step(F(-1.0)),
    ];
    for op in &ops {
        env_op(&mut env, op, &mut budget)?;
    }
    Ok(())
}

fn run_decoded_batch<P: FuzzPlant<N>, const N: usize>(bytes: &[u8]) -> R {
    // What the Python pickle support does: decode, then `check()` (which
    // rejects inconsistent bookkeeping and invalid configs); only "no panic"
    // is checked on what it accepts.
    let Ok(mut b) = postcard::from_bytes::<BatchEnv<P, N>>(bytes) else {
        return Ok(());
    };
    if b.check().is_err() {
        return Ok(());
    }
    b.share_configs();
    b.enable_lanes();
    let _ = b.set_threads(b.threads().clamp(1, 2));
    let n = b.len();
    // Keep the run short (a decoded config is not validated: any substeps).
    if n > MAX_ENVS || b.envs().iter().any(|e| e.config().substeps > 1000) {
        return Ok(());
    }
    let _ = b.step(&vec![0.5; n]);
    let _ = b.reset(None, None);
    let _ = b.step(&vec![-1.0; n]);
    let _ = b.reset(Some(&vec![true; n]), None);
    let _ = b.step(&vec![1.0; n]);
    Ok(())
}

fn run_decoded_controller<P: FuzzPlant<N>, const N: usize>(bytes: &[u8]) -> R {
    // As the Python pickle support does: decode, then `check()`; only
    // "no panic" is checked on what it accepts.
    let Ok(c) = postcard::from_bytes::<Controller<P, N>>(bytes) else {
        return Ok(());
    };
    if c.check().is_err() {
        return Ok(());
    }
    let mut st = c.initial_state();
    let x = SVector::<f64, N>::from_fn(|i, _| 0.1 * (i as f64 + 1.0));
    for k in 0..4 {
        let u = c.control(&mut st, k as f64 * 0.01, &x);
        let _ = c.action(u);
    }
    let _ = c.surface(0.0, &x);
    let _ = c.closed_loop_matrix();
    Ok(())
}

pub fn run_state_bytes(data: &[u8]) -> R {
    let Some((&sel, rest)) = data.split_first() else {
        return Ok(());
    };
    if (sel % 6 >= 4 && ignored("decoded-controller"))
        || (sel % 6 >= 2 && sel % 6 < 4 && ignored("decoded-batch"))
    {
        return Err(Skip);
    }
    match sel % 6 {
        0 => run_decoded_env::<Pendulum, 2>(rest),
        1 => run_decoded_env::<CartPole, 4>(rest),
        2 => run_decoded_batch::<Pendulum, 2>(rest),
        3 => run_decoded_batch::<CartPole, 4>(rest),
        4 => run_decoded_controller::<Pendulum, 2>(rest),
        _ => run_decoded_controller::<CartPole, 4>(rest),
    }
}

/// What the bytes of a `state_bytes` input decode to, in words.
pub fn describe_state_bytes(data: &[u8]) -> String {
    fn show<T: fmt::Debug>(r: Result<T, impl fmt::Display>) -> String {
        match r {
            Ok(v) => format!("{v:#?}"),
            Err(e) => format!("(does not decode: {e})"),
        }
    }
    let Some((&sel, rest)) = data.split_first() else {
        return "(empty)".into();
    };
    match sel % 6 {
        0 => format!(
            "Env<Pendulum, 2>::from_bytes: {}",
            show(Env::<Pendulum, 2>::from_bytes(rest))
        ),
        1 => format!(
            "Env<CartPole, 4>::from_bytes: {}",
            show(Env::<CartPole, 4>::from_bytes(rest))
        ),
        2 => format!(
            "postcard BatchEnv<Pendulum, 2>: {}",
            show(postcard::from_bytes::<BatchEnv<Pendulum, 2>>(rest))
        ),
        3 => format!(
            "postcard BatchEnv<CartPole, 4>: {}",
            show(postcard::from_bytes::<BatchEnv<CartPole, 4>>(rest))
        ),
        4 => format!(
            "postcard Controller<Pendulum, 2>: {}",
            show(postcard::from_bytes::<Controller<Pendulum, 2>>(rest))
        ),
        _ => format!(
            "postcard Controller<CartPole, 4>: {}",
            show(postcard::from_bytes::<Controller<CartPole, 4>>(rest))
        ),
    }
}

/// Valid encodings to seed the `state_bytes` corpus with.
pub fn state_seeds() -> Vec<Vec<u8>> {
    fn with(sel: u8, b: Vec<u8>) -> Vec<u8> {
        let mut v = vec![sel];
        v.extend(b);
        v
    }
    let mut out = Vec::new();
    let mut pe = Env::new(Pendulum::baseline(), 1).expect("baseline");
    pe.reset(None, None).expect("reset");
    pe.step(0.3).expect("step");
    out.push(with(0, pe.to_bytes().expect("bytes")));
    let mut cfg = CartPole::baseline();
    cfg.disturbance = vec![DisturbanceSpec::OrnsteinUhlenbeck { std: 0.5, tau: 0.3 }];
    cfg.obs_noise_std = SVector::from([0.01, 0.0, 0.02, 0.5]); // the noise stream in the layout
    let mut ce = Env::new(cfg, 2).expect("baseline");
    ce.reset(None, None).expect("reset");
    ce.step(-0.3).expect("step");
    out.push(with(1, ce.to_bytes().expect("bytes")));
    let pb = BatchEnv::new(vec![pe.clone(), pe.clone()], AutoresetMode::NextStep, Some(5)).expect("batch");
    out.push(with(2, postcard::to_stdvec(&pb).expect("bytes")));
    let cb = BatchEnv::new(vec![ce.clone()], AutoresetMode::SameStep, None).expect("batch");
    out.push(with(3, postcard::to_stdvec(&cb).expect("bytes")));
    let p = ControllerParams::default();
    let pc = Controller::new(ControllerKind::Oasmc, &p, &pe).expect("controller");
    out.push(with(4, postcard::to_stdvec(&pc).expect("bytes")));
    let cc = Controller::new(ControllerKind::Osmc, &p, &ce).expect("controller");
    out.push(with(5, postcard::to_stdvec(&cc).expect("bytes")));
    out
}
