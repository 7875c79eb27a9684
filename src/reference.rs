//! Reference trajectories `x_d(t)` for tracking tasks (eq. 3: `e = x − x_d`).
//!
//! Regulation to the origin is the default (no terms). Each term drives one
//! "position" coordinate `i` of the state (pendulum: θ; cart-pole: x or θ) and
//! sets its velocity `i + 1` to the exact time derivative, so `x_d` is a
//! consistent state trajectory and controllers also get `ẋ_d` (eq. 33 needs
//! `ẋ_{2d}`).

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

use crate::error::{finite, Error, Result};

/// The signal a reference term follows on its coordinate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ReferenceShape {
    /// `value`.
    Constant {
        /// Set point.
        value: f64,
    },
    /// `offset + amplitude · sin(frequency · t + phase)` (frequency in rad/s).
    Sine {
        /// Peak deviation from `offset`.
        amplitude: f64,
        /// Angular frequency (rad/s).
        frequency: f64,
        /// Phase (rad).
        phase: f64,
        /// Mean value.
        offset: f64,
    },
    /// `amplitude` for `t >= time`, else 0 (its derivative is taken as 0).
    Step {
        /// Set point after the step.
        amplitude: f64,
        /// Switching time (s).
        time: f64,
    },
}

/// One reference term: a shape on a position coordinate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferenceSpec {
    /// The signal.
    pub shape: ReferenceShape,
    /// The state index of the position coordinate it drives.
    pub coordinate: usize,
}

/// The largest reference magnitude: for each term, `|value|`, `|offset| +
/// |amplitude|` and, for a sine, `|amplitude·frequency|` and
/// `|amplitude·frequency²|` (the peaks of `r`, `ṙ`, `r̈`), summed over the
/// terms, must stay at or below it. It equals the largest limit of the
/// state (observations are float32), so `x_d`, `ẋ_d` and the tracking error
/// of any finite state are finite.
pub const MAX_REFERENCE: f64 = 1e38;

/// The kind names [`ReferenceSpec::from_params`] accepts.
pub const REFERENCE_KINDS: &[&str] = &["constant", "sine", "step"];

impl ReferenceSpec {
    /// Builds a term from its kind and `(key, value)` pairs
    /// (`{"kind": "sine", "amplitude": 0.5, "coordinate": 0}`); `positions` are
    /// the plant's position indices (allowed coordinates).
    pub fn from_params(
        kind: &str,
        params: &[(String, f64)],
        label: &str,
        positions: &[usize],
    ) -> Result<Self> {
        let get = |key: &str, default: Option<f64>| -> Result<f64> {
            match params.iter().find(|(k, _)| k == key) {
                Some((_, v)) => finite(&format!("{label}.{key}"), *v),
                None => default.ok_or_else(|| Error::InvalidParameter {
                    name: format!("{label}.{key}"),
                    value: "missing".into(),
                    allowed: format!("a {kind} reference needs {key:?}"),
                }),
            }
        };
        let (keys, shape): (&[&str], _) = match kind {
            "constant" => (
                &["value"],
                ReferenceShape::Constant {
                    value: get("value", None)?,
                },
            ),
            "sine" => (
                &["amplitude", "frequency", "phase", "offset"],
                ReferenceShape::Sine {
                    amplitude: get("amplitude", Some(1.0))?,
                    frequency: get("frequency", Some(1.0))?,
                    phase: get("phase", Some(0.0))?,
                    offset: get("offset", Some(0.0))?,
                },
            ),
            "step" => (
                &["amplitude", "time"],
                ReferenceShape::Step {
                    amplitude: get("amplitude", None)?,
                    time: get("time", Some(0.0))?,
                },
            ),
            _ => {
                return Err(Error::Unknown {
                    what: format!("{label} kind"),
                    name: kind.into(),
                    allowed: REFERENCE_KINDS.join(", "),
                })
            }
        };
        if let Some((k, _)) = params
            .iter()
            .find(|(k, _)| k != "coordinate" && !keys.contains(&k.as_str()))
        {
            return Err(Error::Unknown {
                what: format!("key of the {kind} reference {label}"),
                name: k.clone(),
                allowed: format!("kind, coordinate, {}", keys.join(", ")),
            });
        }
        let c = get("coordinate", Some(positions.first().copied().unwrap_or(0) as f64))?;
        let allowed = || {
            positions
                .iter()
                .map(|p| p.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if c.fract() != 0.0 || c < 0.0 || !positions.contains(&(c as usize)) {
            return Err(Error::param(
                format!("{label}.coordinate"),
                c,
                format!("must be a position index of the state: one of {}", allowed()),
            ));
        }
        let spec = ReferenceSpec {
            shape,
            coordinate: c as usize,
        };
        for (key, what, v) in spec.peaks() {
            if v.is_nan() || v > MAX_REFERENCE {
                return Err(Error::param(
                    format!("{label}.{key}"),
                    format!("{:e}", params.iter().find(|(k, _)| k == key).map_or(0.0, |p| p.1)),
                    format!("{what} = {v:e} must be at most {MAX_REFERENCE:e}"),
                ));
            }
        }
        Ok(spec)
    }

    /// Bounds on `|r|`, `|ṙ|`, `|r̈|` over all times, named by what they
    /// bound (computed as `signal` computes them, so that an overflow there
    /// shows here as inf).
    fn peaks(&self) -> [(&'static str, &'static str, f64); 3] {
        match self.shape {
            ReferenceShape::Constant { value } => [
                ("value", "|value|", value.abs()),
                ("value", "|ṙ|", 0.0),
                ("value", "|r̈|", 0.0),
            ],
            ReferenceShape::Sine {
                amplitude,
                frequency,
                offset,
                ..
            } => {
                let (a, f) = (amplitude.abs(), frequency.abs());
                [
                    ("amplitude", "|offset| + |amplitude|", offset.abs() + a),
                    ("frequency", "|amplitude·frequency|", a * f),
                    ("frequency", "|amplitude·frequency²|", a * f * f),
                ]
            }
            ReferenceShape::Step { amplitude, .. } => [
                ("amplitude", "|amplitude|", amplitude.abs()),
                ("amplitude", "|ṙ|", 0.0),
                ("amplitude", "|r̈|", 0.0),
            ],
        }
    }

    /// The kind name.
    pub fn kind(&self) -> &'static str {
        match self.shape {
            ReferenceShape::Constant { .. } => "constant",
            ReferenceShape::Sine { .. } => "sine",
            ReferenceShape::Step { .. } => "step",
        }
    }

    /// Checks the parameters as [`ReferenceSpec::from_params`] does (for specs
    /// that did not come through it, e.g. decoded ones).
    pub fn validate(&self, label: &str, positions: &[usize]) -> Result<()> {
        let params: Vec<(String, f64)> = self
            .params()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        Self::from_params(self.kind(), &params, label, positions).map(|_| ())
    }

    /// The parameters as `(key, value)` pairs, `coordinate` included.
    pub fn params(&self) -> Vec<(&'static str, f64)> {
        let mut v = match self.shape {
            ReferenceShape::Constant { value } => vec![("value", value)],
            ReferenceShape::Sine {
                amplitude,
                frequency,
                phase,
                offset,
            } => vec![
                ("amplitude", amplitude),
                ("frequency", frequency),
                ("phase", phase),
                ("offset", offset),
            ],
            ReferenceShape::Step { amplitude, time } => vec![("amplitude", amplitude), ("time", time)],
        };
        v.push(("coordinate", self.coordinate as f64));
        v
    }

    /// `(r, ṙ, r̈)` at time `t`.
    #[inline]
    fn signal(&self, t: f64) -> (f64, f64, f64) {
        match self.shape {
            ReferenceShape::Constant { value } => (value, 0.0, 0.0),
            ReferenceShape::Sine {
                amplitude,
                frequency,
                phase,
                offset,
            } => {
                let (s, c) = (frequency * t + phase).sin_cos();
                (
                    offset + amplitude * s,
                    amplitude * frequency * c,
                    -amplitude * frequency * frequency * s,
                )
            }
            ReferenceShape::Step { amplitude, time } => (if t >= time { amplitude } else { 0.0 }, 0.0, 0.0),
        }
    }
}

/// Checks that the terms' peaks of `r`, `ṙ` and `r̈` (see [`MAX_REFERENCE`])
/// sum to at most `MAX_REFERENCE` (each term is checked on its own by
/// [`ReferenceSpec::validate`]), so that their sums stay finite.
pub fn check_total(specs: &[ReferenceSpec]) -> Result<()> {
    for k in 0..3 {
        let total: f64 = specs.iter().map(|s| s.peaks()[k].2).sum();
        if total.is_nan() || total > MAX_REFERENCE {
            return Err(Error::param(
                "reference",
                format!("terms whose peaks of {} sum to {total:e}", ["r", "ṙ", "r̈"][k]),
                format!("the sum must be at most {MAX_REFERENCE:e}"),
            ));
        }
    }
    Ok(())
}

/// `x_d(t)` and `ẋ_d(t)` from a sum of reference terms (zero when there are none).
#[inline]
pub fn evaluate<const N: usize>(specs: &[ReferenceSpec], t: f64) -> (SVector<f64, N>, SVector<f64, N>) {
    let mut x = SVector::<f64, N>::zeros();
    let mut xd = SVector::<f64, N>::zeros();
    if specs.is_empty() {
        return (x, xd); // regulation to the origin, the common case
    }
    for s in specs {
        let (r, rd, rdd) = s.signal(t);
        let i = s.coordinate;
        if i + 1 < N {
            x[i] += r;
            x[i + 1] += rd;
            xd[i] += rd;
            xd[i + 1] += rdd;
        }
    }
    (x, xd)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kv(pairs: &[(&str, f64)]) -> Vec<(String, f64)> {
        pairs.iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }

    #[test]
    fn sine_reference_is_consistent() {
        let s = ReferenceSpec::from_params(
            "sine",
            &kv(&[("amplitude", 0.5), ("frequency", 2.0), ("coordinate", 2.0)]),
            "reference",
            &[0, 2],
        )
        .unwrap();
        let (x, xd) = evaluate::<4>(&[s], 0.3);
        assert_eq!(x[0], 0.0);
        assert!((x[2] - 0.5 * 0.6f64.sin()).abs() < 1e-15);
        assert!((x[3] - 1.0 * 0.6f64.cos()).abs() < 1e-15);
        assert_eq!(xd[2], x[3]);
        assert!((xd[3] + 2.0 * 0.6f64.sin()).abs() < 1e-15);
    }

    #[test]
    fn peaks_of_r_and_its_derivatives_are_bounded() {
        let sine = |a: f64, f: f64| {
            ReferenceSpec::from_params(
                "sine",
                &kv(&[("amplitude", a), ("frequency", f)]),
                "reference",
                &[0],
            )
        };
        // The issue's case: r̈ = a·f² overflows to inf.
        let err = sine(1e160, 1e160).unwrap_err().to_string();
        assert!(err.starts_with("reference.amplitude = 1e160 is invalid"), "{err}");
        let err = sine(1e20, 1e10).unwrap_err().to_string();
        assert!(
            err.starts_with("reference.frequency = 1e10 is invalid: |amplitude·frequency²| = 1e40"),
            "{err}"
        );
        assert!(sine(1e18, 1e10).is_ok());
        // a = 0 makes every derivative 0, however large f (no 0·inf).
        let zero = sine(0.0, 1e300).unwrap();
        let (x, xd) = evaluate::<2>(&[zero], 1.0);
        assert!(x.iter().chain(xd.iter()).all(|v| v.is_finite()));
        let c = |v: f64| ReferenceSpec::from_params("constant", &kv(&[("value", v)]), "r", &[0]).unwrap();
        assert!(check_total(&[c(1e38)]).is_ok());
        let err = check_total(&[c(1e38), c(1e38)]).unwrap_err().to_string();
        assert!(
            err.starts_with("reference = terms whose peaks of r sum to 2e38"),
            "{err}"
        );
    }

    #[test]
    fn bad_references() {
        assert!(ReferenceSpec::from_params("sine", &kv(&[("coordinate", 1.0)]), "r", &[0, 2]).is_err());
        assert!(ReferenceSpec::from_params("sine", &kv(&[("coordinate", 0.5)]), "r", &[0, 2]).is_err());
        assert!(ReferenceSpec::from_params("ramp", &[], "r", &[0]).is_err());
        assert!(ReferenceSpec::from_params("constant", &[], "r", &[0]).is_err());
        assert!(
            ReferenceSpec::from_params("constant", &kv(&[("value", 1.0), ("x", 1.0)]), "r", &[0]).is_err()
        );
        let s = ReferenceSpec::from_params("step", &kv(&[("amplitude", 1.0)]), "r", &[0]).unwrap();
        let again: Vec<(String, f64)> = s.params().iter().map(|(k, v)| (k.to_string(), *v)).collect();
        assert_eq!(
            ReferenceSpec::from_params(s.kind(), &again, "r", &[0]).unwrap(),
            s
        );
    }
}
