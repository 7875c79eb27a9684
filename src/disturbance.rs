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
use crate::rng::uniform;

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
    /// `a · sin(ω t + φ)` with `a`, `ω` and `φ` drawn afresh at every reset
    /// from the episode's seeded RNG (in that order): `a` uniform in
    /// `[amplitude_low, amplitude_high]`, `ω` log-uniform in
    /// `[frequency_low, frequency_high]` (`frequency_low > 0`), `φ` uniform in
    /// `[phase_low, phase_high]`. Domain randomization of the disturbance, one
    /// sine per episode. (Last of the variants: the stored form of the others
    /// is unchanged.)
    RandomSine {
        /// Lowest peak value.
        amplitude_low: f64,
        /// Highest peak value.
        amplitude_high: f64,
        /// Lowest angular frequency (rad/s), `> 0`.
        frequency_low: f64,
        /// Highest angular frequency (rad/s).
        frequency_high: f64,
        /// Lowest phase (rad).
        phase_low: f64,
        /// Highest phase (rad).
        phase_high: f64,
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
pub const DISTURBANCE_KINDS: &[&str] = &[
    "sine",
    "constant",
    "step",
    "impulse",
    "white_noise",
    "ou",
    "random_sine",
];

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
            "random_sine" => {
                let range = |key: &str, lo: Option<f64>, hi: Option<f64>| -> Result<(f64, f64)> {
                    let (kl, kh) = (format!("{key}_low"), format!("{key}_high"));
                    let l = get(label, kind, params, &kl, lo)?;
                    let h = get(label, kind, params, &kh, hi)?;
                    if l > h {
                        let given = params.iter().any(|(p, _)| *p == kh);
                        let default = if given { "" } else { " (its default; set it too)" };
                        return Err(Error::param(
                            format!("{label}.{kl}"),
                            l,
                            format!("must be <= {kh} = {h}{default}"),
                        ));
                    }
                    Ok((l, h))
                };
                let (amplitude_low, amplitude_high) = range("amplitude", None, None)?;
                let (frequency_low, frequency_high) = range("frequency", Some(1.0), Some(1.0))?;
                positive(&format!("{label}.frequency_low"), frequency_low)?;
                let (phase_low, phase_high) = range("phase", Some(0.0), Some(std::f64::consts::TAU))?;
                (
                    &[
                        "amplitude_low",
                        "amplitude_high",
                        "frequency_low",
                        "frequency_high",
                        "phase_low",
                        "phase_high",
                    ],
                    DisturbanceSpec::RandomSine {
                        amplitude_low,
                        amplitude_high,
                        frequency_low,
                        frequency_high,
                        phase_low,
                        phase_high,
                    },
                )
            }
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
            DisturbanceSpec::RandomSine {
                amplitude_low,
                amplitude_high,
                ..
            } => {
                if amplitude_low.abs() > amplitude_high.abs() {
                    ("amplitude_low", amplitude_low.abs())
                } else {
                    ("amplitude_high", amplitude_high.abs())
                }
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
            DisturbanceSpec::RandomSine { .. } => "random_sine",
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
            DisturbanceSpec::RandomSine {
                amplitude_low,
                amplitude_high,
                frequency_low,
                frequency_high,
                phase_low,
                phase_high,
            } => vec![
                ("amplitude_low", amplitude_low),
                ("amplitude_high", amplitude_high),
                ("frequency_low", frequency_low),
                ("frequency_high", frequency_high),
                ("phase_low", phase_low),
                ("phase_high", phase_high),
            ],
        }
    }

    /// Whether the term draws from the RNG at every control period (a noise
    /// term; a random sine draws only at a reset).
    pub(crate) fn draws_each_step(&self) -> bool {
        matches!(
            self,
            DisturbanceSpec::WhiteNoise { .. } | DisturbanceSpec::OrnsteinUhlenbeck { .. }
        )
    }

    /// Whether the term draws from the RNG.
    pub fn is_random(&self) -> bool {
        matches!(
            self,
            DisturbanceSpec::WhiteNoise { .. }
                | DisturbanceSpec::OrnsteinUhlenbeck { .. }
                | DisturbanceSpec::RandomSine { .. }
        )
    }

    /// How many values of a [`Disturbance`]'s `held` the term owns: its
    /// sample (noise; 0 for a deterministic term), or the episode's
    /// amplitude, frequency and phase (a random sine).
    fn slots(&self) -> usize {
        match self {
            DisturbanceSpec::RandomSine { .. } => 3,
            _ => 1,
        }
    }

    /// The deterministic part at time `t` (0 for random kinds; a random sine's
    /// value is its episode's, [`Disturbance::eval`]).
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
            DisturbanceSpec::WhiteNoise { .. }
            | DisturbanceSpec::OrnsteinUhlenbeck { .. }
            | DisturbanceSpec::RandomSine { .. } => 0.0,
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
            DisturbanceSpec::RandomSine { .. } => Some(self.scale().1),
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

/// Each term with the index of its first value in a [`Disturbance`]'s `held`
/// (a term owns [`DisturbanceSpec::slots`] values).
fn with_starts(specs: &[DisturbanceSpec]) -> impl Iterator<Item = (&DisturbanceSpec, usize)> {
    specs.iter().scan(0, |next, s| {
        let at = *next;
        *next += s.slots();
        Some((s, at))
    })
}

/// A sum of disturbance terms with the held values of its random terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Disturbance {
    specs: Vec<DisturbanceSpec>,
    /// What each term holds, in the terms' order ([`DisturbanceSpec::slots`]):
    /// a noise term its current sample, a deterministic term 0, a random sine
    /// its episode's amplitude, frequency and phase.
    held: Vec<f64>,
    /// Sum of the noise terms' samples (and of the deterministic terms' 0s):
    /// the random part of `d` held over the current control period.
    held_sum: f64,
}

impl Disturbance {
    /// A disturbance from its terms (none: `d ≡ 0`). Until the first
    /// [`Disturbance::reset`] the noise terms hold 0 and a random sine is the
    /// one at its ranges' lower ends.
    pub fn new(specs: Vec<DisturbanceSpec>) -> Self {
        let mut held = Vec::with_capacity(specs.len());
        for s in &specs {
            match *s {
                DisturbanceSpec::RandomSine {
                    amplitude_low,
                    frequency_low,
                    phase_low,
                    ..
                } => held.extend([amplitude_low, frequency_low, phase_low]),
                _ => held.push(0.0),
            }
        }
        let mut d = Disturbance {
            specs,
            held,
            held_sum: 0.0, // (as without random sines: no terms, or noise terms' zeros)
        };
        if d.specs.iter().any(|s| s.slots() != 1) {
            // The empty sum, -0, where random sines are the only terms: what `reset` gives.
            d.held_sum = d.noise_sum();
        }
        d
    }

    /// The terms.
    pub fn specs(&self) -> &[DisturbanceSpec] {
        &self.specs
    }

    /// Starts an episode: draws the first sample of each noise term and each
    /// random sine's amplitude, frequency and phase, term by term.
    pub fn reset<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        for (spec, j) in with_starts(&self.specs) {
            match *spec {
                DisturbanceSpec::WhiteNoise { std } | DisturbanceSpec::OrnsteinUhlenbeck { std, .. } => {
                    self.held[j] = std * rng.sample::<f64, _>(StandardNormal);
                }
                DisturbanceSpec::RandomSine {
                    amplitude_low,
                    amplitude_high,
                    frequency_low,
                    frequency_high,
                    phase_low,
                    phase_high,
                } => {
                    // Clamped: `lo == hi` may round to a neighbour, which the decode check refuses.
                    let mut draw = |lo: f64, hi: f64| uniform(rng, lo, hi).clamp(lo, hi);
                    let h = &mut self.held[j..j + 3];
                    h[0] = draw(amplitude_low, amplitude_high);
                    let lf = draw(frequency_low.ln(), frequency_high.ln());
                    h[1] = if frequency_low == frequency_high {
                        frequency_low
                    } else {
                        lf.exp().clamp(frequency_low, frequency_high)
                    };
                    h[2] = draw(phase_low, phase_high);
                }
                _ => self.held[j] = 0.0,
            }
        }
        self.held_sum = self.noise_sum();
    }

    /// The sum of the noise terms' samples and the deterministic terms' 0s, in
    /// the terms' order (without random sines: the sum of `held`).
    fn noise_sum(&self) -> f64 {
        with_starts(&self.specs)
            .filter(|(s, _)| s.slots() == 1)
            .map(|(_, j)| self.held[j])
            .sum()
    }

    /// Moves the random terms on by one control period `dt`. Ornstein–Uhlenbeck
    /// uses its exact discretization `x ← a·x + std·√(1 − a²)·ξ`, `a = e^{−dt/τ}`.
    /// A random sine keeps its episode's draw.
    #[inline]
    pub fn advance<R: Rng + ?Sized>(&mut self, rng: &mut R, dt: f64) {
        if self.specs.is_empty() {
            return;
        }
        let mut any = false;
        for (spec, j) in with_starts(&self.specs) {
            match *spec {
                DisturbanceSpec::WhiteNoise { std } => {
                    self.held[j] = std * rng.sample::<f64, _>(StandardNormal);
                    any = true;
                }
                DisturbanceSpec::OrnsteinUhlenbeck { std, tau } => {
                    let a = (-dt / tau).exp();
                    let h = &mut self.held[j];
                    *h = a * *h + std * (1.0 - a * a).sqrt() * rng.sample::<f64, _>(StandardNormal);
                    any = true;
                }
                _ => {}
            }
        }
        if any {
            self.held_sum = self.noise_sum();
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
        for (s, j) in with_starts(&self.specs) {
            if let DisturbanceSpec::RandomSine { .. } = s {
                let (a, w, p) = (self.held[j], self.held[j + 1], self.held[j + 2]);
                acc += a * crate::trig::sin_cos(w * t + p).0;
            } else {
                acc += s.at(t);
            }
        }
        acc + self.held_sum
    }

    /// The random part held over the current control period.
    #[inline]
    pub(crate) fn held_sum(&self) -> f64 {
        self.held_sum
    }

    /// Each random sine's episode draw `[amplitude, frequency, phase]`, in the
    /// terms' order (what [`Disturbance::eval`] reads).
    #[inline]
    pub(crate) fn random_sines(&self) -> impl Iterator<Item = [f64; 3]> + '_ {
        with_starts(&self.specs)
            .filter(|(s, _)| matches!(s, DisturbanceSpec::RandomSine { .. }))
            .map(|(_, j)| [self.held[j], self.held[j + 1], self.held[j + 2]])
    }

    /// Whether the held values fit the terms (what decoded data may break):
    /// as many as the terms own, `held_sum` their noise sum, bit for bit, and
    /// each random sine's draw within its ranges.
    pub(crate) fn is_consistent(&self) -> bool {
        if self.held.len() != self.specs.iter().map(DisturbanceSpec::slots).sum::<usize>() {
            return false;
        }
        for (s, j) in with_starts(&self.specs) {
            if let DisturbanceSpec::RandomSine {
                amplitude_low,
                amplitude_high,
                frequency_low,
                frequency_high,
                phase_low,
                phase_high,
            } = *s
            {
                let h = &self.held[j..j + 3];
                let within = |v: f64, lo: f64, hi: f64| (lo..=hi).contains(&v);
                if !(within(h[0], amplitude_low, amplitude_high)
                    && within(h[1], frequency_low, frequency_high)
                    && within(h[2], phase_low, phase_high))
                {
                    return false;
                }
            }
        }
        self.specs.is_empty() || self.noise_sum().to_bits() == self.held_sum.to_bits()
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
    use std::f64::consts::TAU;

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
                "random_sine" => kv(&[("amplitude_low", 0.1), ("amplitude_high", 0.3)]),
                _ => kv(&[("amplitude", 0.3)]),
            };
            let s = DisturbanceSpec::from_params(kind, &base, "d").unwrap();
            assert_eq!(s.kind(), *kind);
            let again = kv(&s.params());
            assert_eq!(DisturbanceSpec::from_params(s.kind(), &again, "d").unwrap(), s);
        }
    }

    #[test]
    fn random_sines_draw_per_episode_within_their_ranges() {
        let spec = DisturbanceSpec::from_params(
            "random_sine",
            &kv(&[
                ("amplitude_low", 0.5),
                ("amplitude_high", 1.5),
                ("frequency_low", 0.3),
                ("frequency_high", 5.0),
            ]),
            "d",
        )
        .unwrap();
        assert_eq!(spec.bound(), Some(1.5));
        let mut d = Disturbance::new(vec![spec, DisturbanceSpec::Constant { value: 0.25 }]);
        assert!(d.is_consistent(), "before the first reset too");
        // Without random sines the stored form is as it was: held_sum +0, not the empty sum -0.
        for specs in [vec![], vec![DisturbanceSpec::WhiteNoise { std: 1.0 }]] {
            let plain = Disturbance::new(specs);
            assert_eq!(plain.held_sum.to_bits(), 0.0f64.to_bits());
            assert!(plain.is_consistent());
        }
        let alone = Disturbance::new(vec![spec]);
        assert!(
            alone.is_consistent(),
            "a random sine alone (its noise sum is the empty sum)"
        );
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut draws = Vec::new();
        for _ in 0..2000 {
            d.reset(&mut rng);
            assert!(d.is_consistent());
            let (a, w, p) = (d.held[0], d.held[1], d.held[2]);
            assert!((0.5..=1.5).contains(&a) && (0.3..=5.0).contains(&w) && (0.0..=TAU).contains(&p));
            // The episode's sine plus the constant, held over the episode.
            d.advance(&mut rng, 0.01);
            for t in [0.0, 0.37, 4.2] {
                assert!((d.eval(t) - (a * (w * t + p).sin() + 0.25)).abs() < 1e-12);
            }
            draws.push((a, w, p));
        }
        // Log-uniform frequencies: the median is the geometric mean of the range.
        let mut ws: Vec<f64> = draws.iter().map(|d| d.1).collect();
        ws.sort_by(f64::total_cmp);
        assert!(
            (ws[1000] / (0.3f64 * 5.0).sqrt() - 1.0).abs() < 0.1,
            "median {}",
            ws[1000]
        );
        let mean_a = draws.iter().map(|d| d.0).sum::<f64>() / 2000.0;
        assert!((mean_a - 1.0).abs() < 0.03, "mean amplitude {mean_a}");
        // The same seed, the same draws.
        let mut again = Disturbance::new(d.specs().to_vec());
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        again.reset(&mut rng);
        assert_eq!(&again.held[..3], &[draws[0].0, draws[0].1, draws[0].2]);
        // A fixed range draws its one value, bit for bit.
        let fixed = DisturbanceSpec::RandomSine {
            amplitude_low: 0.2,
            amplitude_high: 0.2,
            frequency_low: 0.3,
            frequency_high: 0.3,
            phase_low: 1.0,
            phase_high: 1.0,
        };
        let mut f = Disturbance::new(vec![fixed]);
        f.reset(&mut rng);
        assert_eq!(f.held, vec![0.2, 0.3, 1.0]);
        // A draw outside the ranges (decoded data) is not consistent.
        f.held[1] = 0.31;
        assert!(!f.is_consistent());
    }

    #[test]
    fn bad_random_sines_are_errors() {
        let err = |pairs: &[(&str, f64)]| {
            DisturbanceSpec::from_params("random_sine", &kv(pairs), "disturbance[0]")
                .unwrap_err()
                .to_string()
        };
        let e = err(&[("amplitude_low", 1.0)]);
        assert!(
            e.contains("disturbance[0].amplitude_high") && e.contains("missing"),
            "{e}"
        );
        let e = err(&[("amplitude_low", 1.0), ("amplitude_high", 0.5)]);
        assert!(
            e.contains("amplitude_low = 1") && e.contains("<= amplitude_high = 0.5"),
            "{e}"
        );
        assert!(!e.contains("default"), "{e}");
        let e = err(&[
            ("amplitude_low", 0.0),
            ("amplitude_high", 1.0),
            ("frequency_low", 2.0),
        ]);
        assert!(e.contains("frequency_high = 1 (its default; set it too)"), "{e}");
        let e = err(&[
            ("amplitude_low", 0.0),
            ("amplitude_high", 1.0),
            ("frequency_low", 0.0),
        ]);
        assert!(e.contains("frequency_low"), "{e}");
        let e = err(&[
            ("amplitude_low", 0.0),
            ("amplitude_high", 1.0),
            ("amplitude", 1.0),
        ]);
        assert!(
            e.contains("amplitude") && e.contains("amplitude_low, amplitude_high"),
            "{e}"
        );
        let e = err(&[("amplitude_low", 0.0), ("amplitude_high", 1e39)]);
        assert!(e.contains("amplitude_high"), "{e}");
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
