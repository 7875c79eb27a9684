//! A learned policy: a multilayer perceptron with frozen observation
//! normalization, evaluated exactly as stable-baselines3 evaluates its
//! deterministic actions, without torch.
//!
//! The forward pass of one observation `o` (all of SB3's MLP policies on a
//! flat `Box` observation space, `FlattenExtractor`):
//!
//! 1. normalization (SB3's `VecNormalize.normalize_obs`, in `f64`):
//!    `z = clip((o − mean) / sqrt(var + ε), −clip_obs, clip_obs)`, then
//!    rounded to `f32` (torch's `obs.float()`);
//! 2. hidden layers `h ← act(W h + b)` (`tanh` or `relu`), all in `f32` as in
//!    torch, and a final linear layer `a = W h + b`;
//! 3. the output transform: `clip(a, −1, 1)` for PPO (the Gaussian's mean,
//!    clipped to the action space by `BasePolicy.predict`) or `tanh(a)` for
//!    SAC (the squashed mean) and TD3 (the actor ends in `nn.Tanh`).
//!
//! An *odd* policy ([`Mlp::with_odd`]) applies the output transform to
//! `(a(o) − a(−o)) / 2` instead of `a(o)`, where `a` is steps 1-2 (the
//! normalization of `−o` is that of the raw observation `−o`). Its action
//! is an odd function of the observation, as every law of a plant that is
//! symmetric under `(x, u) → (−x, −u)` can be, and it is exactly zero at the
//! origin. This is the policy class `oasmc_gym.agents.symmetric` trains.
//!
//! A batch is evaluated layer by layer as matrix products (the `matrixmultiply`
//! GEMM kernels, chosen at run time for the CPU). Every row of a batch is
//! computed by the same kernel in the same order, so a row's action does not
//! depend on the batch it is part of (one env and a batch agree to the bit).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The hidden layers' activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// `tanh` (SB3 PPO's default, `nn.Tanh`).
    Tanh,
    /// `max(x, 0)` (SB3 SAC's and TD3's default, `nn.ReLU`).
    Relu,
}

impl Activation {
    /// Parses `"tanh"` or `"relu"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "tanh" => Ok(Activation::Tanh),
            "relu" => Ok(Activation::Relu),
            _ => Err(Error::Unknown {
                what: "activation".into(),
                name: s.into(),
                allowed: "tanh, relu".into(),
            }),
        }
    }

    /// The name [`Activation::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Tanh => "tanh",
            Activation::Relu => "relu",
        }
    }

    #[inline]
    fn apply(self, v: &mut [f32]) {
        match self {
            Activation::Tanh => v.iter_mut().for_each(|x| *x = tanh(*x)),
            Activation::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
        }
    }
}

/// What turns the last layer's output into an action in `[−1, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum OutputTransform {
    /// `clip(a, −1, 1)` (SB3 PPO).
    Clip,
    /// `tanh(a)` (SB3 SAC and TD3).
    Tanh,
}

impl OutputTransform {
    /// Parses `"clip"` or `"tanh"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "clip" => Ok(OutputTransform::Clip),
            "tanh" => Ok(OutputTransform::Tanh),
            _ => Err(Error::Unknown {
                what: "output transform".into(),
                name: s.into(),
                allowed: "clip, tanh".into(),
            }),
        }
    }

    /// The name [`OutputTransform::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            OutputTransform::Clip => "clip",
            OutputTransform::Tanh => "tanh",
        }
    }

    #[inline]
    fn apply(self, v: &mut [f32]) {
        match self {
            // NaN stays NaN here; the controller maps a non-finite action to 0.
            OutputTransform::Clip => v.iter_mut().for_each(|x| *x = x.clamp(-1.0, 1.0)),
            OutputTransform::Tanh => v.iter_mut().for_each(|x| *x = tanh(*x)),
        }
    }
}

/// One dense layer `y = W x + b`, `W` of shape (out, in) stored row-major (as
/// torch's `nn.Linear.weight`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dense {
    /// Output width.
    pub n_out: usize,
    /// Input width.
    pub n_in: usize,
    /// `n_out·n_in` weights, row-major.
    pub weight: Vec<f32>,
    /// `n_out` biases.
    pub bias: Vec<f32>,
}

/// Frozen observation statistics (SB3's `VecNormalize`: `obs_rms.mean`,
/// `obs_rms.var`, `epsilon`, `clip_obs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalization {
    /// Running mean, one per observation entry.
    pub mean: Vec<f64>,
    /// Running variance, one per observation entry (`>= 0`).
    pub var: Vec<f64>,
    /// Added to the variance before the square root (`> 0`).
    pub epsilon: f64,
    /// Normalized observations are clipped to `[−clip_obs, clip_obs]` (`> 0`).
    pub clip_obs: f64,
}

/// A validated MLP policy (see the module documentation for its forward pass).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    layers: Vec<Dense>,
    activation: Activation,
    output: OutputTransform,
    normalization: Option<ObsNormalization>,
    /// Whether the pre-output is made odd (see the module documentation).
    odd: bool,
}

/// Rows of a batch evaluated together (keeps the activations in cache).
const CHUNK: usize = 256;

impl Mlp {
    /// Validates and builds a policy: at least one layer, every layer's
    /// weight and bias of the sizes it declares, each layer's input the
    /// previous one's output, all values finite, the normalization (if any)
    /// the width of the first layer's input. Every error names the layer or
    /// the statistic that is wrong.
    pub fn new(
        layers: Vec<Dense>,
        activation: Activation,
        output: OutputTransform,
        normalization: Option<ObsNormalization>,
    ) -> Result<Self> {
        if layers.is_empty() {
            return Err(Error::param("layers", 0, "a policy needs at least one layer"));
        }
        if layers.len() > 64 {
            return Err(Error::param("layers", layers.len(), "must be at most 64 layers"));
        }
        for (i, l) in layers.iter().enumerate() {
            if l.n_out == 0 || l.n_in == 0 || l.n_out > 65_536 || l.n_in > 65_536 {
                return Err(Error::Shape {
                    name: format!("layer {i} weight"),
                    expected: "(out, in) with 1 <= out, in <= 65536".into(),
                    got: format!("({}, {})", l.n_out, l.n_in),
                });
            }
            if l.weight.len() != l.n_out * l.n_in {
                return Err(Error::Shape {
                    name: format!("layer {i} weight"),
                    expected: format!("({}, {}) = {} values", l.n_out, l.n_in, l.n_out * l.n_in),
                    got: format!("{} values", l.weight.len()),
                });
            }
            if l.bias.len() != l.n_out {
                return Err(Error::Shape {
                    name: format!("layer {i} bias"),
                    expected: format!("({},)", l.n_out),
                    got: format!("({},)", l.bias.len()),
                });
            }
            if i > 0 && l.n_in != layers[i - 1].n_out {
                return Err(Error::Shape {
                    name: format!("layer {i} weight"),
                    expected: format!(
                        "(out, {}) (layer {} has {} outputs)",
                        layers[i - 1].n_out,
                        i - 1,
                        layers[i - 1].n_out
                    ),
                    got: format!("({}, {})", l.n_out, l.n_in),
                });
            }
            if let Some(j) = l.weight.iter().position(|v| !v.is_finite()) {
                return Err(Error::param(
                    format!("layer {i} weight[{}, {}]", j / l.n_in, j % l.n_in),
                    l.weight[j],
                    "must be finite",
                ));
            }
            if let Some(j) = l.bias.iter().position(|v| !v.is_finite()) {
                return Err(Error::param(
                    format!("layer {i} bias[{j}]"),
                    l.bias[j],
                    "must be finite",
                ));
            }
        }
        if let Some(n) = &normalization {
            let dim = layers[0].n_in;
            for (name, v) in [("obs_mean", &n.mean), ("obs_var", &n.var)] {
                if v.len() != dim {
                    return Err(Error::Shape {
                        name: name.into(),
                        expected: format!("({dim},) (the first layer's input width)"),
                        got: format!("({},)", v.len()),
                    });
                }
            }
            if let Some(j) = n.mean.iter().position(|v| !v.is_finite()) {
                return Err(Error::param(
                    format!("obs_mean[{j}]"),
                    n.mean[j],
                    "must be finite",
                ));
            }
            if let Some(j) = n.var.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(Error::param(
                    format!("obs_var[{j}]"),
                    n.var[j],
                    "must be finite and >= 0",
                ));
            }
            crate::error::positive("epsilon", n.epsilon)?;
            crate::error::positive("clip_obs", n.clip_obs)?;
        }
        Ok(Mlp {
            layers,
            activation,
            output,
            normalization,
            odd: false,
        })
    }

    /// This policy, made odd (`true`) or not: the output transform is applied
    /// to `(a(o) − a(−o)) / 2` (see the module documentation).
    #[must_use]
    pub fn with_odd(mut self, odd: bool) -> Self {
        self.odd = odd;
        self
    }

    /// Whether the policy is odd ([`Mlp::with_odd`]).
    pub fn odd(&self) -> bool {
        self.odd
    }

    /// Re-validates (for deserialized data).
    pub fn check(&self) -> Result<()> {
        Mlp::new(
            self.layers.clone(),
            self.activation,
            self.output,
            self.normalization.clone(),
        )
        .map(|_| ())
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.layers[0].n_in
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].n_out
    }

    /// The layers.
    pub fn layers(&self) -> &[Dense] {
        &self.layers
    }

    /// The hidden activation.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// The output transform.
    pub fn output(&self) -> OutputTransform {
        self.output
    }

    /// The observation statistics, if the policy normalizes its input.
    pub fn normalization(&self) -> Option<&ObsNormalization> {
        self.normalization.as_ref()
    }

    /// Actions for `n = obs.len() / obs_dim` observations (row-major), written
    /// to `actions` (`n·act_dim`, row-major). A non-finite observation gives a
    /// non-finite action for its row only.
    pub fn forward(&self, obs: &[f64], actions: &mut [f32]) -> Result<()> {
        let (d, m) = (self.obs_dim(), self.act_dim());
        if obs.len() % d != 0 || actions.len() != obs.len() / d * m {
            return Err(Error::Shape {
                name: "observations".into(),
                expected: format!("(n, {d}) observations and (n, {m}) actions"),
                got: format!(
                    "{} observation values, {} action values",
                    obs.len(),
                    actions.len()
                ),
            });
        }
        let n = obs.len() / d;
        let width = self.layers.iter().map(|l| l.n_out.max(l.n_in)).max().unwrap_or(d);
        let rows = n.min(CHUNK);
        let mut x = vec![0f32; rows * width];
        let mut y = vec![0f32; rows * width];
        // The mirrored pass of an odd policy (empty otherwise).
        let mirror = if self.odd { rows * width } else { 0 };
        let (mut xm, mut ym) = (vec![0f32; mirror], vec![0f32; mirror]);
        for start in (0..n).step_by(CHUNK) {
            let r = (n - start).min(CHUNK);
            let rows_in = &obs[start * d..(start + r) * d];
            self.pre_output(rows_in, 1.0, r, &mut x, &mut y);
            let out = &mut x[..r * m];
            if self.odd {
                self.pre_output(rows_in, -1.0, r, &mut xm, &mut ym);
                for (a, b) in out.iter_mut().zip(&xm[..r * m]) {
                    *a = 0.5 * (*a - *b);
                }
            }
            self.output.apply(out);
            actions[start * m..(start + r) * m].copy_from_slice(out);
        }
        Ok(())
    }

    /// Steps 1-2 of the forward pass for the `r` observations `sign · obs`
    /// (`sign` is ±1): the last layer's output lands in `x[..r·act_dim]`.
    fn pre_output(&self, obs: &[f64], sign: f64, r: usize, x: &mut Vec<f32>, y: &mut Vec<f32>) {
        let d = self.obs_dim();
        self.normalize(obs, sign, &mut x[..r * d]);
        for (li, l) in self.layers.iter().enumerate() {
            dense(l, r, &x[..r * l.n_in], &mut y[..r * l.n_out]);
            if li + 1 < self.layers.len() {
                self.activation.apply(&mut y[..r * l.n_out]);
            }
            std::mem::swap(x, y);
        }
    }

    /// The network's input for the observations `sign · obs` (`sign` is ±1, so `sign · v` is
    /// `v` or `−v` exactly).
    fn normalize(&self, obs: &[f64], sign: f64, out: &mut [f32]) {
        match &self.normalization {
            None => out.iter_mut().zip(obs).for_each(|(o, &v)| *o = (sign * v) as f32),
            Some(n) => {
                let d = n.mean.len();
                for (row_out, row) in out.chunks_exact_mut(d).zip(obs.chunks_exact(d)) {
                    for j in 0..d {
                        let z = (sign * row[j] - n.mean[j]) / (n.var[j] + n.epsilon).sqrt();
                        // numpy's clip: min(max(z, lo), hi); NaN propagates.
                        row_out[j] = z.max(-n.clip_obs).min(n.clip_obs) as f32;
                    }
                }
            }
        }
    }
}

/// `tanh` in `f32` as a branch-free rational function (the minimax
/// approximation Eigen uses for `float`, odd degree 13 over even degree 6, on
/// `[−7.9, 7.9]` where it reaches ±1 in `f32`), so that a layer's activations
/// vectorize; the library's `tanhf` is a scalar call costing more than the
/// layer's matrix product. Within 1e-6 of the exact value (a test checks it on
/// a dense grid); NaN stays NaN.
#[inline]
fn tanh(x: f32) -> f32 {
    const A: [f32; 7] = [
        4.893_524_6e-3,
        6.372_619_3e-4,
        1.485_722_4e-5,
        5.122_297e-8,
        -8.604_672e-11,
        2.000_188e-13,
        -2.760_768_5e-16,
    ];
    const B: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347_1e-4, 1.198_258_4e-6];
    let x = x.clamp(-7.905_311, 7.905_311);
    let x2 = x * x;
    let mut p = A[6];
    for a in A[..6].iter().rev() {
        p = p * x2 + a;
    }
    let q = ((B[3] * x2 + B[2]) * x2 + B[1]) * x2 + B[0];
    x * p / q
}

/// `y = x Wᵀ + b` for `rows` rows: `x` is (rows, in), `y` (rows, out), both
/// row-major.
fn dense(l: &Dense, rows: usize, x: &[f32], y: &mut [f32]) {
    debug_assert!(x.len() == rows * l.n_in && y.len() == rows * l.n_out);
    for row in y.chunks_exact_mut(l.n_out) {
        row.copy_from_slice(&l.bias);
    }
    if x.len() != rows * l.n_in || y.len() != rows * l.n_out || l.weight.len() != l.n_out * l.n_in {
        return; // unreachable: the callers size the buffers from the validated layers
    }
    // SAFETY: the three slices hold exactly (rows × in), (in × out) read
    // through W's transposed strides, and (rows × out) elements, as checked
    // just above; C does not alias A or B (distinct borrows).
    unsafe {
        matrixmultiply::sgemm(
            rows,
            l.n_in,
            l.n_out,
            1.0,
            x.as_ptr(),
            l.n_in as isize,
            1,
            l.weight.as_ptr(),
            1,
            l.n_in as isize,
            1.0,
            y.as_mut_ptr(),
            l.n_out as isize,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer(n_out: usize, n_in: usize, seed: u32) -> Dense {
        // A small deterministic pseudo-random generator (no test dependency).
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32 - 0.5) * 0.8
        };
        Dense {
            n_out,
            n_in,
            weight: (0..n_out * n_in).map(|_| next()).collect(),
            bias: (0..n_out).map(|_| next()).collect(),
        }
    }

    fn net(act: Activation, out: OutputTransform) -> Mlp {
        Mlp::new(
            vec![layer(16, 4, 1), layer(8, 16, 2), layer(1, 8, 3)],
            act,
            out,
            Some(ObsNormalization {
                mean: vec![0.1, -0.2, 0.3, 0.0],
                var: vec![2.0, 0.5, 1.0, 0.0],
                epsilon: 1e-8,
                clip_obs: 5.0,
            }),
        )
        .unwrap()
    }

    /// The forward pass written out naively in f64 (the definition).
    fn reference(m: &Mlp, o: &[f64]) -> f64 {
        let a = if m.odd() {
            let minus: Vec<f64> = o.iter().map(|v| -v).collect();
            0.5 * (reference_pre(m, o) - reference_pre(m, &minus))
        } else {
            reference_pre(m, o)
        };
        match m.output() {
            OutputTransform::Clip => a.clamp(-1.0, 1.0),
            OutputTransform::Tanh => a.tanh(),
        }
    }

    /// The last layer's output, naively in f64.
    fn reference_pre(m: &Mlp, o: &[f64]) -> f64 {
        let n = m.normalization().unwrap();
        let mut h: Vec<f64> = o
            .iter()
            .enumerate()
            .map(|(j, v)| ((v - n.mean[j]) / (n.var[j] + n.epsilon).sqrt()).clamp(-n.clip_obs, n.clip_obs))
            .collect();
        for (i, l) in m.layers().iter().enumerate() {
            let mut y: Vec<f64> = (0..l.n_out)
                .map(|r| {
                    f64::from(l.bias[r])
                        + (0..l.n_in)
                            .map(|c| f64::from(l.weight[r * l.n_in + c]) * h[c])
                            .sum::<f64>()
                })
                .collect();
            if i + 1 < m.layers().len() {
                for v in &mut y {
                    *v = match m.activation() {
                        Activation::Tanh => v.tanh(),
                        Activation::Relu => v.max(0.0),
                    };
                }
            }
            h = y;
        }
        h[0]
    }

    #[test]
    fn forward_matches_the_definition_and_rows_are_batch_independent() {
        for act in [Activation::Tanh, Activation::Relu] {
            for (out, odd) in [OutputTransform::Clip, OutputTransform::Tanh]
                .into_iter()
                .flat_map(|o| [(o, false), (o, true)])
            {
                let m = net(act, out).with_odd(odd);
                assert_eq!(m.odd(), odd);
                let n = 1000;
                let obs: Vec<f64> = (0..n * 4)
                    .map(|i| ((i * 7919) % 1000) as f64 / 100.0 - 5.0)
                    .collect();
                let mut batch = vec![0f32; n];
                m.forward(&obs, &mut batch).unwrap();
                for (i, row) in obs.chunks_exact(4).enumerate() {
                    let mut one = [0f32; 1];
                    m.forward(row, &mut one).unwrap();
                    assert_eq!(
                        one[0].to_bits(),
                        batch[i].to_bits(),
                        "row {i} differs alone and in a batch"
                    );
                    let r = reference(&m, row);
                    assert!(
                        (f64::from(batch[i]) - r).abs() < 1e-5,
                        "{act:?} {out:?} odd {odd} row {i}: {} vs {r}",
                        batch[i]
                    );
                }
            }
        }
    }

    #[test]
    fn an_odd_policy_is_odd_and_zero_at_the_origin() {
        for out in [OutputTransform::Clip, OutputTransform::Tanh] {
            let plain = net(Activation::Tanh, out);
            let m = plain.clone().with_odd(true);
            let mut zero = [1f32; 1];
            m.forward(&[0.0; 4], &mut zero).unwrap();
            assert_eq!(zero[0], 0.0);
            let mut p0 = [0f32; 1];
            plain.forward(&[0.0; 4], &mut p0).unwrap();
            assert_ne!(p0[0], 0.0, "the plain network has a bias at the origin");
            let obs: Vec<f64> = (0..400)
                .map(|i| ((i * 7919) % 1000) as f64 / 200.0 - 2.5)
                .collect();
            let minus: Vec<f64> = obs.iter().map(|v| -v).collect();
            let (mut a, mut b) = (vec![0f32; 100], vec![0f32; 100]);
            m.forward(&obs, &mut a).unwrap();
            m.forward(&minus, &mut b).unwrap();
            for (i, (p, q)) in a.iter().zip(&b).enumerate() {
                assert_eq!(p.to_bits(), (-q).to_bits(), "row {i}: {p} and {q}");
            }
        }
    }

    #[test]
    fn fast_tanh_is_tanh() {
        let mut worst = 0f64;
        for i in -2_000_000..=2_000_000 {
            let x = i as f32 * 1e-5;
            worst = worst.max((f64::from(tanh(x)) - f64::from(x).tanh()).abs());
        }
        for x in [8.0f32, 20.0, 1e30, f32::INFINITY] {
            assert_eq!(tanh(x), 1.0);
            assert_eq!(tanh(-x), -1.0);
        }
        assert!(tanh(f32::NAN).is_nan());
        assert!(worst < 1e-6, "largest error {worst:e}");
    }

    #[test]
    fn bad_networks_are_errors_naming_the_part() {
        let ok = || vec![layer(16, 4, 1), layer(1, 16, 2)];
        let build = |l: Vec<Dense>, n: Option<ObsNormalization>| {
            Mlp::new(l, Activation::Tanh, OutputTransform::Clip, n)
                .unwrap_err()
                .to_string()
        };
        assert!(build(vec![], None).contains("layers"));
        let mut l = ok();
        l[1] = layer(1, 15, 2);
        assert!(build(l, None).contains("layer 1 weight"));
        let mut l = ok();
        l[0].bias.pop();
        assert!(build(l, None).contains("layer 0 bias"));
        let mut l = ok();
        l[0].weight[5] = f32::NAN;
        assert!(build(l, None).contains("layer 0 weight[1, 1]"));
        let norm = |mean: Vec<f64>, var: Vec<f64>, eps: f64, clip: f64| {
            Some(ObsNormalization {
                mean,
                var,
                epsilon: eps,
                clip_obs: clip,
            })
        };
        assert!(build(ok(), norm(vec![0.0; 3], vec![1.0; 4], 1e-8, 10.0)).contains("obs_mean"));
        assert!(
            build(ok(), norm(vec![0.0; 4], vec![1.0, -1.0, 1.0, 1.0], 1e-8, 10.0)).contains("obs_var[1]")
        );
        assert!(build(ok(), norm(vec![0.0; 4], vec![1.0; 4], 0.0, 10.0)).contains("epsilon"));
        assert!(build(ok(), norm(vec![0.0; 4], vec![1.0; 4], 1e-8, f64::NAN)).contains("clip_obs"));
        let m = Mlp::new(ok(), Activation::Tanh, OutputTransform::Clip, None).unwrap();
        assert!(m.forward(&[0.0; 5], &mut [0.0; 1]).is_err());
        assert!(m.forward(&[0.0; 8], &mut [0.0; 1]).is_err());
    }
}
