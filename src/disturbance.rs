//! External disturbances `d(t)`, entering the last state equation (eq. 1).
//!
//! A [`Disturbance`] is the sum of any number of [`DisturbanceSpec`] terms.
//! Deterministic kinds are evaluated at every integration stage time; random
//! kinds draw from the episode's seeded RNG once per control period and hold
//! that value over it (a zero-order hold, like a sampled noise generator), so
//! an episode is reproducible from its seed.

use rand::{Rng, RngExt};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{finite, non_negative, positive, Error, Result};

/// One disturbance term. Frequencies are in rad/s, times in s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum DisturbanceSpec {
    /// `amplitude · sin(frequency · t + phase)`. The paper uses `2 sin t`
    /// (pendulum) and `0.2 sin t` (cart-pole).
    Sine {
        /// Peak value.
        amplitude: f64,
        /// Angular frequency (rad/s).
        frequency: f64,
        /// Phase (rad).
        phase: f64,
    },
    /// A constant bias `value`.
    Constant {
        /// The bias.
        value: f64,
    },
    /// `amplitude` for `t >= time`, else 0.
    Step {
        /// Height after the step.
        amplitude: f64,
        /// Switching time (s).
        time: f64,
    },
    /// A rectangular pulse of height `amplitude` on `[time, time + duration)`
    /// (area `amplitude · duration`), the sampled stand-in for an impulse.
    Impulse {
        /// Height of the pulse.
        amplitude: f64,
        /// Start time (s).
        time: f64,
        /// Width (s), `> 0`.
        duration: f64,
    },
    /// Gaussian white noise `N(0, std²)`, a new sample each control period.
    WhiteNoise {
        /// Standard deviation of each sample.
        std: f64,
    },
    /// Band-limited noise: an Ornstein–Uhlenbeck process with stationary
    /// standard deviation `std` and correlation time `tau` (bandwidth
    /// `1/tau` rad/s), sampled exactly once per control period and started
    /// from its stationary distribution.
    OrnsteinUhlenbeck {
        /// Stationary standard deviation.
        std: f64,
        /// Correlation time (s), `> 0`.
        tau: f64,
    },
}

/// The largest disturbance scale: the sum over the terms of each term's
/// amplitude (sine, step, impulse), `|value|` (constant) or `std` (noise)
/// must stay at or below it, as must each term's own. It equals the largest
/// actuator limit: `d` enters the dynamics as an input does. With it, `d(t)`
/// and every noise sample are finite: a standard normal variate of the
/// sampler is below 40 in magnitude, and an Ornstein–Uhlenbeck sample is at
/// most `std · 40 · (1 + √((1 + a)/(1 − a)))` with `a = e^{−dt/τ}`, where
/// `1 − a >= 2⁻⁵³` whenever `a < 1` (and `a = 1` holds the first sample), so
/// below `std · 6e9`.
pub const MAX_DISTURBANCE: f64 = 1e38;

/// The kind names [`DisturbanceSpec::from_params`] accepts.
pub const DISTURBANCE_KINDS: &[&str] = &["sine", "constant", "step", "impulse", "white_noise", "ou"];

/// Looks up `key` in `params`, with an optional default.
fn get(label: &str, kind: &str, params: &[(String, f64)], key: &str, default: Option<f64>) -> Result<f64> {
    match params.iter().find(|(k, _)| k == key) {
        Some((_, v)) => finite(&format!("{label}.{key}"), *v),
        None => default.ok_or_else(|| Error::InvalidParameter {
            name: format!("{label}.{key}"),
            value: "missing".into(),
            allowed: format!("a {kind} disturbance needs {key:?}"),
        }),
    }
}

impl DisturbanceSpec {
    /// Builds a term from its kind and `(key, value)` pairs, as a Python dict
    /// `{"kind": "sine", "amplitude": 2.0, ...}` gives them. `label` names the
    /// term in error messages (e.g. `disturbance[1]`). Unknown keys, missing
    /// required keys and out-of-range values are errors.
    pub fn from_params(kind: &str, params: &[(String, f64)], label: &str) -> Result<Self> {
        let (keys, spec): (&[&str], _) = match kind {
            "sine" => (
                &["amplitude", "frequency", "phase"],
                DisturbanceSpec::Sine {
                    amplitude: get(label, kind, params, "amplitude", Some(1.0))?,
                    frequency: get(label, kind, params, "frequency", Some(1.0))?,
                    phase: get(label, kind, params, "phase", Some(0.0))?,
                },
            ),
            "constant" => (
                &["value"],
                DisturbanceSpec::Constant {
                    value: get(label, kind, params, "value", None)?,
                },
            ),
            "step" => (
                &["amplitude", "time"],
                DisturbanceSpec::Step {
                    amplitude: get(label, kind, params, "amplitude", None)?,
                    time: get(label, kind, params, "time", Some(0.0))?,
                },
            ),
            "impulse" => (
                &["amplitude", "time", "duration"],
                DisturbanceSpec::Impulse {
                    amplitude: get(label, kind, params, "amplitude", None)?,
                    time: get(label, kind, params, "time", Some(0.0))?,
                    duration: positive(
                        &format!("{label}.duration"),
                        get(label, kind, params, "duration", Some(0.01))?,
                    )?,
                },
            ),
            "white_noise" => (
                &["std"],
                DisturbanceSpec::WhiteNoise {
                    std: non_negative(&format!("{label}.std"), get(label, kind, params, "std", None)?)?,
                },
            ),
            "ou" | "ornstein_uhlenbeck" => (
                &["std", "tau"],
                DisturbanceSpec::OrnsteinUhlenbeck {
                    std: non_negative(&format!("{label}.std"), get(label, kind, params, "std", None)?)?,
                    tau: positive(
                        &format!("{label}.tau"),
                        get(label, kind, params, "tau", Some(1.0))?,
                    )?,
                },
            ),
            _ => {
                return Err(Error::Unknown {
                    what: format!("{label} kind"),
                    name: kind.into(),
                    allowed: DISTURBANCE_KINDS.join(", "),
                })
            }
        };
        if let Some((k, _)) = params.iter().find(|(k, _)| !keys.contains(&k.as_str())) {
            return Err(Error::Unknown {
                what: format!("key of the {kind} disturbance {label}"),
                name: k.clone(),
                allowed: format!("kind, {}", keys.join(", ")),
            });
        }
        let (key, scale) = spec.scale();
        if scale > MAX_DISTURBANCE {
            return Err(Error::param(
                format!("{label}.{key}"),
                format!("{scale:e}"),
                format!("must be at most {MAX_DISTURBANCE:e} in magnitude"),
            ));
        }
        Ok(spec)
    }

    /// The parameter that scales the term and its magnitude: the amplitude
    /// (`|value|` of a constant) or the noise's `std`.
    fn scale(&self) -> (&'static str, f64) {
        match *self {
            DisturbanceSpec::Sine { amplitude, .. }
            | DisturbanceSpec::Step { amplitude, .. }
            | DisturbanceSpec::Impulse { amplitude, .. } => ("amplitude", amplitude.abs()),
            DisturbanceSpec::Constant { value } => ("value", value.abs()),
            DisturbanceSpec::WhiteNoise { std } | DisturbanceSpec::OrnsteinUhlenbeck { std, .. } => {
                ("std", std)
            }
        }
    }

    /// The kind name.
    pub fn kind(&self) -> &'static str {
        match self {
            DisturbanceSpec::Sine { .. } => "sine",
            DisturbanceSpec::Constant { .. } => "constant",
            DisturbanceSpec::Step { .. } => "step",
            DisturbanceSpec::Impulse { .. } => "impulse",
            DisturbanceSpec::WhiteNoise { .. } => "white_noise",
            DisturbanceSpec::OrnsteinUhlenbeck { .. } => "ou",
        }
    }

    /// Checks the parameters as [`DisturbanceSpec::from_params`] does (for
    /// specs that did not come through it, e.g. decoded ones).
    pub fn validate(&self, label: &str) -> Result<()> {
        let params: Vec<(String, f64)> = self
            .params()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        Self::from_params(self.kind(), &params, label).map(|_| ())
    }

    /// The parameters as `(key, value)` pairs (the inverse of `from_params`).
    pub fn params(&self) -> Vec<(&'static str, f64)> {
        match *self {
            DisturbanceSpec::Sine {
                amplitude,
                frequency,
                phase,
            } => vec![
                ("amplitude", amplitude),
                ("frequency", frequency),
                ("phase", phase),
            ],
            DisturbanceSpec::Constant { value } => vec![("value", value)],
            DisturbanceSpec::Step { amplitude, time } => vec![("amplitude", amplitude), ("time", time)],
            DisturbanceSpec::Impulse {
                amplitude,
                time,
                duration,
            } => vec![("amplitude", amplitude), ("time", time), ("duration", duration)],
            DisturbanceSpec::WhiteNoise { std } => vec![("std", std)],
            DisturbanceSpec::OrnsteinUhlenbeck { std, tau } => vec![("std", std), ("tau", tau)],
        }
    }

    /// Whether the term draws from the RNG.
    pub fn is_random(&self) -> bool {
        matches!(
            self,
            DisturbanceSpec::WhiteNoise { .. } | DisturbanceSpec::OrnsteinUhlenbeck { .. }
        )
    }

    /// The deterministic part at time `t` (0 for random kinds).
    #[inline]
    pub(crate) fn at(&self, t: f64) -> f64 {
        match *self {
            DisturbanceSpec::Sine {
                amplitude,
                frequency,
                phase,
            } => amplitude * crate::trig::sin_cos(frequency * t + phase).0,
            DisturbanceSpec::Constant { value } => value,
            DisturbanceSpec::Step { amplitude, time } => {
                if t >= time {
                    amplitude
                } else {
                    0.0
                }
            }
            DisturbanceSpec::Impulse {
                amplitude,
                time,
                duration,
            } => {
                if t >= time && t < time + duration {
                    amplitude
                } else {
                    0.0
                }
            }
            DisturbanceSpec::WhiteNoise { .. } | DisturbanceSpec::OrnsteinUhlenbeck { .. } => 0.0,
        }
    }

    /// A bound `γ` with `|term(t)| <= γ` for all t, or `None` (Gaussian noise).
    pub fn bound(&self) -> Option<f64> {
        match *self {
            DisturbanceSpec::Sine { amplitude, .. }
            | DisturbanceSpec::Step { amplitude, .. }
            | DisturbanceSpec::Impulse { amplitude, .. } => Some(amplitude.abs()),
            DisturbanceSpec::Constant { value } => Some(value.abs()),
            DisturbanceSpec::WhiteNoise { std } | DisturbanceSpec::OrnsteinUhlenbeck { std, .. } => {
                (std == 0.0).then_some(0.0)
            }
        }
    }
}

/// Checks that the terms' scales (amplitudes, `|value|`s, `std`s) sum to at
/// most [`MAX_DISTURBANCE`] (each term is checked on its own by
/// [`DisturbanceSpec::validate`]), so that their sum `d(t)` stays finite.
pub fn check_total(specs: &[DisturbanceSpec]) -> Result<()> {
    let total: f64 = specs.iter().map(|s| s.scale().1).sum();
    if total > MAX_DISTURBANCE {
        return Err(Error::param(
            "disturbance",
            format!("terms whose amplitudes and stds sum to {total:e}"),
            format!("the sum must be at most {MAX_DISTURBANCE:e}"),
        ));
    }
    Ok(())
}

/// A sum of disturbance terms with the held values of its random terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Disturbance {
    specs: Vec<DisturbanceSpec>,
    /// The current sample of each random term (0 for deterministic ones).
    held: Vec<f64>,
    /// Sum of `held`: the random part of `d` over the current control period.
    held_sum: f64,
}

impl Disturbance {
    /// A disturbance from its terms (none: `d ≡ 0`).
    pub fn new(specs: Vec<DisturbanceSpec>) -> Self {
        let held = vec![0.0; specs.len()];
        Disturbance {
            specs,
            held,
            held_sum: 0.0,
        }
    }

    /// The terms.
    pub fn specs(&self) -> &[DisturbanceSpec] {
        &self.specs
    }

    /// Starts an episode: draws the first sample of each random term.
    pub fn reset<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        for (spec, h) in self.specs.iter().zip(self.held.iter_mut()) {
            *h = match *spec {
                DisturbanceSpec::WhiteNoise { std } | DisturbanceSpec::OrnsteinUhlenbeck { std, .. } => {
                    std * rng.sample::<f64, _>(StandardNormal)
                }
                _ => 0.0,
            };
        }
        self.held_sum = self.held.iter().sum();
    }

    /// Moves the random terms on by one control period `dt`. Ornstein–Uhlenbeck
    /// uses its exact discretization `x ← a·x + std·√(1 − a²)·ξ`, `a = e^{−dt/τ}`.
    #[inline]
    pub fn advance<R: Rng + ?Sized>(&mut self, rng: &mut R, dt: f64) {
        if self.specs.is_empty() {
            return;
        }
        let mut any = false;
        for (spec, h) in self.specs.iter().zip(self.held.iter_mut()) {
            match *spec {
                DisturbanceSpec::WhiteNoise { std } => {
                    *h = std * rng.sample::<f64, _>(StandardNormal);
                    any = true;
                }
                DisturbanceSpec::OrnsteinUhlenbeck { std, tau } => {
                    let a = (-dt / tau).exp();
                    *h = a * *h + std * (1.0 - a * a).sqrt() * rng.sample::<f64, _>(StandardNormal);
                    any = true;
                }
                _ => {}
            }
        }
        if any {
            self.held_sum = self.held.iter().sum();
        }
    }

    /// `d(t)` during the current control period.
    #[inline]
    pub fn eval(&self, t: f64) -> f64 {
        if self.specs.is_empty() {
            return 0.0;
        }
        // Written out (what `sum` does), as `eval_lanes` repeats it.
        let mut acc = -0.0;
        for s in &self.specs {
            acc += s.at(t);
        }
        acc + self.held_sum
    }

    /// The random part held over the current control period.
    #[inline]
    pub(crate) fn held_sum(&self) -> f64 {
        self.held_sum
    }

    /// Whether the held values fit the terms (what decoded data may break):
    /// one per term, and `held_sum` their sum, bit for bit.
    pub(crate) fn is_consistent(&self) -> bool {
        self.held.len() == self.specs.len()
            && (self.specs.is_empty() || self.held.iter().sum::<f64>().to_bits() == self.held_sum.to_bits())
    }

    /// `γ` with `|d(t)| <= γ`, or `None` when a Gaussian term makes it unbounded.
    pub fn bound(&self) -> Option<f64> {
        self.specs.iter().map(|s| s.bound()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn kv(pairs: &[(&str, f64)]) -> Vec<(String, f64)> {
        pairs.iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }

    #[test]
    fn scales_are_bounded_alone_and_summed() {
        let c = |v: f64| DisturbanceSpec::from_params("constant", &kv(&[("value", v)]), "d");
        assert!(c(-MAX_DISTURBANCE).is_ok());
        let err = c(1.0000001e38).unwrap_err().to_string();
        assert!(err.starts_with("d.value = 1.0000001e38 is invalid"), "{err}");
        let ou = DisturbanceSpec::from_params("ou", &kv(&[("std", 1e308)]), "d").unwrap_err();
        assert!(ou.to_string().starts_with("d.std = 1e308"), "{ou}");
        let s = DisturbanceSpec::from_params("sine", &kv(&[("amplitude", 1e39)]), "d").unwrap_err();
        assert!(s.to_string().starts_with("d.amplitude"), "{s}");
        // Each term within the bound, their sum beyond it.
        let two = vec![c(1e38).unwrap(), c(-1e38).unwrap()];
        assert!(check_total(&two[..1]).is_ok());
        let err = check_total(&two).unwrap_err().to_string();
        assert!(
            err.starts_with("disturbance = terms whose amplitudes and stds sum to 2e38"),
            "{err}"
        );
    }

    #[test]
    fn the_largest_accepted_noise_stays_finite() {
        // std at the bound, a correlation time that makes a = e^{-dt/τ} the
        // largest double below 1 (the worst case of the OU recursion).
        let specs = vec![
            DisturbanceSpec::OrnsteinUhlenbeck {
                std: MAX_DISTURBANCE / 2.0,
                tau: 1e-3 / 1.2e-16,
            },
            DisturbanceSpec::WhiteNoise {
                std: MAX_DISTURBANCE / 2.0,
            },
        ];
        check_total(&specs).unwrap();
        let mut d = Disturbance::new(specs);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        d.reset(&mut rng);
        for _ in 0..10_000 {
            d.advance(&mut rng, 1e-3);
            assert!(d.eval(0.0).is_finite());
        }
    }

    #[test]
    fn sine_defaults_and_value() {
        let s = DisturbanceSpec::from_params("sine", &kv(&[("amplitude", 2.0)]), "d").unwrap();
        assert_eq!(
            s,
            DisturbanceSpec::Sine {
                amplitude: 2.0,
                frequency: 1.0,
                phase: 0.0
            }
        );
        let d = Disturbance::new(vec![s]);
        assert!((d.eval(0.5) - 2.0 * 0.5f64.sin()).abs() < 1e-15);
        assert_eq!(d.bound(), Some(2.0));
    }

    #[test]
    fn sum_of_terms() {
        let d = Disturbance::new(vec![
            DisturbanceSpec::Constant { value: 0.5 },
            DisturbanceSpec::Step {
                amplitude: 1.0,
                time: 1.0,
            },
            DisturbanceSpec::Impulse {
                amplitude: 10.0,
                time: 2.0,
                duration: 0.1,
            },
        ]);
        assert_eq!(d.eval(0.0), 0.5);
        assert_eq!(d.eval(1.0), 1.5);
        assert_eq!(d.eval(2.05), 11.5);
        assert_eq!(d.eval(2.1), 1.5);
        assert_eq!(d.bound(), Some(11.5));
    }

    #[test]
    fn bad_specs_are_errors() {
        assert!(DisturbanceSpec::from_params("sin", &[], "d").is_err());
        assert!(DisturbanceSpec::from_params("sine", &kv(&[("amp", 1.0)]), "d").is_err());
        assert!(DisturbanceSpec::from_params("sine", &kv(&[("amplitude", f64::NAN)]), "d").is_err());
        assert!(DisturbanceSpec::from_params("white_noise", &[], "d").is_err());
        assert!(DisturbanceSpec::from_params("white_noise", &kv(&[("std", -1.0)]), "d").is_err());
        assert!(DisturbanceSpec::from_params("ou", &kv(&[("std", 1.0), ("tau", 0.0)]), "d").is_err());
        assert!(
            DisturbanceSpec::from_params("impulse", &kv(&[("amplitude", 1.0), ("duration", 0.0)]), "d")
                .is_err()
        );
        let e = DisturbanceSpec::from_params(
            "step",
            &kv(&[("amplitude", 1.0), ("when", 1.0)]),
            "disturbance[2]",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("when") && e.contains("disturbance[2]") && e.contains("time"),
            "{e}"
        );
    }

    #[test]
    fn params_round_trip() {
        for kind in DISTURBANCE_KINDS {
            let base = match *kind {
                "constant" => kv(&[("value", 0.3)]),
                "white_noise" => kv(&[("std", 0.3)]),
                "ou" => kv(&[("std", 0.3), ("tau", 0.2)]),
                _ => kv(&[("amplitude", 0.3)]),
            };
            let s = DisturbanceSpec::from_params(kind, &base, "d").unwrap();
            assert_eq!(s.kind(), *kind);
            let again = kv(&s.params());
            assert_eq!(DisturbanceSpec::from_params(s.kind(), &again, "d").unwrap(), s);
        }
    }

    #[test]
    fn noise_is_reproducible_and_has_the_right_statistics() {
        let specs = vec![
            DisturbanceSpec::WhiteNoise { std: 2.0 },
            DisturbanceSpec::OrnsteinUhlenbeck { std: 0.5, tau: 0.1 },
        ];
        let run = |seed: u64| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut d = Disturbance::new(specs.clone());
            d.reset(&mut rng);
            let mut out = Vec::new();
            for _ in 0..20_000 {
                out.push((d.held[0], d.held[1]));
                d.advance(&mut rng, 0.01);
            }
            out
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        let n = a.len() as f64;
        let var_w = a.iter().map(|p| p.0 * p.0).sum::<f64>() / n;
        let var_ou = a.iter().map(|p| p.1 * p.1).sum::<f64>() / n;
        assert!((var_w.sqrt() - 2.0).abs() < 0.05, "white std {}", var_w.sqrt());
        assert!((var_ou.sqrt() - 0.5).abs() < 0.05, "OU std {}", var_ou.sqrt());
        // OU lag-1 autocorrelation is e^{-dt/tau}.
        let lag1 = a.windows(2).map(|w| w[0].1 * w[1].1).sum::<f64>() / (n - 1.0) / var_ou;
        assert!((lag1 - (-0.1f64).exp()).abs() < 0.02, "OU lag-1 {lag1}");
        // White noise is uncorrelated.
        let lag1w = a.windows(2).map(|w| w[0].0 * w[1].0).sum::<f64>() / (n - 1.0) / var_w;
        assert!(lag1w.abs() < 0.03, "white lag-1 {lag1w}");
    }
}
