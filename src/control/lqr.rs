//! Linear-quadratic regulator design: continuous and discrete algebraic Riccati equations.
//!
//! The CARE (the OASMC paper's eq. 21) `A'P + PA − P B R⁻¹ B' P + Q = 0` with `K = R⁻¹ B' P`
//! (eq. 20) and the DARE `P = A'PA − A'PB (R + B'PB)⁻¹ B'PA + Q` with `K = (R + B'PB)⁻¹ B'PA`,
//! for `u = −K x` and the stabilizing `P = P' ⪰ 0` (`A − BK` Hurwitz / Schur stable).
//!
//! One method for both: `[I; P]` spans the stable invariant subspace of a Hamiltonian matrix,
//! from its sign function (scaled Newton iteration, structure kept): for the CARE
//! `[[A, −G], [−Q, −A']]`, `G = B R⁻¹ B'`, for the DARE the Cayley transform `(L + M)⁻¹(L − M)`
//! of the pencil `[[A, 0], [−Q, I]] − λ [[I, G], [0, A']]`; Newton's method (Kleinman / Hewer)
//! refines `P`. A result has a verified stable `A − BK` and a relative residual
//! `‖F(P)‖_F / Σ ‖terms of F‖_F ≤ 1e-8`; else a PBH test tells "not stabilizable" from "no
//! stabilizing solution". Never panics.

#![allow(clippy::toplevel_ref_arg)] // inside nalgebra's `stack!`

use nalgebra::{stack, Cholesky, Complex, DMatrix, DVector, Schur, SymmetricEigen, SVD};

use crate::error::Error;

/// The dense matrices of this module.
pub type Matrix = DMatrix<f64>;

const SYMMETRY_TOL: f64 = 1e-10; // ‖X − X'‖_F ≤ SYMMETRY_TOL ‖X‖_F for X = Q, R
const PSD_TOL: f64 = 1e-10; // Q ⪰ 0 if λ_min(Q) ≥ −PSD_TOL ‖Q‖₂
const ACCEPT_RESIDUAL: f64 = 1e-8; // largest relative residual of a solution
const MAX_ITER: usize = 100; // most sign-function iterations and Newton steps
const PBH_TOL: f64 = 1e-7; // σ_min([A − λI, B]) ≤ PBH_TOL ‖[A, B]‖_F: λ is uncontrollable

/// The stabilizing `p` (`n × n`), the gain `k` (`m × n`, `u = −K x`), the relative `residual`
/// (module docs) and the `iterations` (sign function plus Newton steps).
#[derive(Debug, Clone)]
pub struct RiccatiSolution {
    pub p: Matrix,
    pub k: Matrix,
    pub residual: f64,
    pub iterations: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Time {
    Continuous,
    Discrete,
}

/// The stabilizing solution of the CARE, `K = R⁻¹ B' P` (`A − BK` Hurwitz).
///
/// # Errors
///
/// [`Error::Shape`] or [`Error::InvalidParameter`] (naming the matrix or entry) for bad data,
/// [`Error::Design`] (saying why) when there is no stabilizing solution.
pub fn solve_care(a: &Matrix, b: &Matrix, q: &Matrix, r: &Matrix) -> Result<RiccatiSolution, Error> {
    solve(Time::Continuous, a, b, q, r)
}

/// The stabilizing solution of the DARE, `K = (R + B'PB)⁻¹ B'PA` (`A − BK` Schur stable).
///
/// # Errors
///
/// As for [`solve_care`].
pub fn solve_dare(a: &Matrix, b: &Matrix, q: &Matrix, r: &Matrix) -> Result<RiccatiSolution, Error> {
    solve(Time::Discrete, a, b, q, r)
}

/// The continuous-time LQR gain `K` of [`solve_care`] (`u = −K x`), or its error.
pub fn lqr_gain(a: &Matrix, b: &Matrix, q: &Matrix, r: &Matrix) -> Result<Matrix, Error> {
    solve_care(a, b, q, r).map(|s| s.k)
}

/// The discrete-time LQR gain `K` of [`solve_dare`] (`u[k] = −K x[k]`), or its error.
pub fn dlqr_gain(a: &Matrix, b: &Matrix, q: &Matrix, r: &Matrix) -> Result<Matrix, Error> {
    solve_dare(a, b, q, r).map(|s| s.k)
}

/// Validation, sign function, Newton, verification. A panic in nalgebra (on a NaN from extreme
/// data) becomes "did not converge" (the hook still prints it: swapping it would race threads).
fn solve(time: Time, a: &Matrix, b: &Matrix, q: &Matrix, r: &Matrix) -> Result<RiccatiSolution, Error> {
    let what = format!("the {}", ["DARE", "CARE"][(time == Time::Continuous) as usize]);
    let not_converged = |it, res: f64| Error::Design {
        what: what.clone(),
        why: format!("did not converge: relative residual {res:e} (at most 1e-8) after {it} iterations"),
    };
    let run = || {
        let prob = Problem::new(time, a, b, q, r)?;
        // Q → Q/α and G → αG have equal norms; then P = α P_scaled.
        let alpha = Some((prob.q.norm() / prob.g.norm()).sqrt()).filter(|s| s.is_finite() && *s > 0.0);
        let alpha = alpha.unwrap_or(1.0);
        let (g, q) = (&prob.g * alpha, &prob.q / alpha);
        let id = Matrix::identity(a.nrows(), a.nrows());
        let h = match time {
            Time::Continuous => Some(stack![a, -g; -q, -a.transpose()]),
            Time::Discrete => stack![a + &id, &g; -&q, a.transpose() + &id]
                .lu()
                .solve(&stack![a - &id, -&g; -&q, &id - a.transpose()]),
        };
        let no_sign = || prob.diagnose("the matrix sign iteration broke down");
        let sign = h.filter(all_finite).and_then(hamiltonian_sign);
        let (sign, sign_iters) = sign.ok_or_else(no_sign)?;
        let start = stable_subspace_graph(&sign).and_then(|p| prob.eval(&(p * alpha)));
        let start = start.ok_or_else(|| prob.diagnose("the stable invariant subspace is not [I; P]"))?;
        let (Eval { p, k, rel, .. }, steps) = prob.newton(start);
        prob.verify_stable(&k)?;
        let iterations = sign_iters + steps;
        let sol = RiccatiSolution {
            p,
            k,
            residual: rel,
            iterations,
        };
        (rel <= ACCEPT_RESIDUAL)
            .then_some(sol)
            .ok_or_else(|| not_converged(iterations, rel))
    };
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)).unwrap_or(Err(not_converged(0, f64::NAN)))
}

/// Validated data: symmetrised `Q` and `R`, `G = B R⁻¹ B'`.
struct Problem<'a> {
    time: Time,
    a: &'a Matrix,
    b: &'a Matrix,
    q: Matrix,
    r: Matrix,
    g: Matrix,
}

/// A candidate: `P`, `K`, the residual matrix `F(P)` and the relative residual.
#[derive(Clone)]
struct Eval {
    p: Matrix,
    k: Matrix,
    f: Matrix,
    rel: f64,
}

impl<'a> Problem<'a> {
    fn new(time: Time, a: &'a Matrix, b: &'a Matrix, q: &Matrix, r: &Matrix) -> Result<Self, Error> {
        let (n, m) = (a.nrows(), b.ncols());
        for (name, x, want, ok) in [
            ("A", a, "n x n with n >= 1".to_string(), n > 0 && a.ncols() == n),
            ("B", b, format!("{n} x m with m >= 1"), b.nrows() == n && m > 0),
            ("Q", q, format!("{n}x{n}"), q.shape() == (n, n)),
            ("R", r, format!("{m}x{m}"), r.shape() == (m, m)),
        ] {
            let got = format!("{}x{}", x.nrows(), x.ncols());
            if !ok {
                return Err(Error::Shape {
                    name: format!("matrix {name}"),
                    expected: want,
                    got,
                });
            }
        }
        [("A", a), ("B", b), ("Q", q), ("R", r)]
            .into_iter()
            .try_for_each(|(name, x)| check_finite(name, x))?;
        let r_err = |d: String| Error::param("R", rows(r), format!("must be positive definite: {d}"));
        let q_err = |d| Error::param("Q", rows(q), format!("must be positive semidefinite: {d}"));
        let (r, r_min, r_max) = symmetric_eigen_range(r).map_err(r_err)?;
        let thr = 10.0 * m as f64 * f64::EPSILON * r_max.abs();
        if r_min <= thr {
            return Err(r_err(format!(
                "smallest eigenvalue {r_min:e} <= 10 m eps λ_max = {thr:e}"
            )));
        }
        let (q, q_min, q_max) = symmetric_eigen_range(q).map_err(q_err)?;
        let tol = PSD_TOL * q_max.abs().max(q_min.abs());
        if q_min < -tol {
            return Err(q_err(format!(
                "smallest eigenvalue {q_min:e} < -1e-10 ||Q||_2 = -{tol:e}"
            )));
        }
        let chol = Cholesky::new(r.clone()).ok_or_else(|| r_err("Cholesky failed".into()))?;
        let z = chol.l().solve_lower_triangular(&b.transpose());
        let z = z.ok_or_else(|| r_err("singular".into()))?;
        let g = z.transpose() * z; // G = B R⁻¹ B' = Z'Z with Z = L⁻¹ B'
        Ok(Problem { time, a, b, q, r, g })
    }

    /// Residual and gain at `p` (`None` if not finite or `R + B'PB` is not positive definite).
    fn eval(&self, p: &Matrix) -> Option<Eval> {
        let p = Some(sym(p)).filter(|p| p.shape() == self.a.shape() && all_finite(p))?;
        let (at, bt) = (self.a.transpose(), self.b.transpose());
        let d = self.time == Time::Discrete;
        // K = S⁻¹ Y with S = R, Y = B'P (CARE) or S = R + B'PB, Y = B'PA (DARE); then Y'S⁻¹Y.
        let (s, y) = if d {
            (&self.r + &bt * &p * self.b, &bt * &p * self.a)
        } else {
            (self.r.clone(), &bt * &p)
        };
        let l = Cholesky::new(sym(&s))?.l();
        let z = l.solve_lower_triangular(&y)?;
        let k = l.transpose().solve_upper_triangular(&z)?;
        let (quad, q) = (-(z.transpose() * &z), self.q.clone());
        let terms = match d {
            false => [&at * &p, &p * self.a, quad, q],
            true => [sym(&(&at * &p * self.a)), -&p, quad, q],
        };
        let f = &terms[0] + &terms[1] + &terms[2] + &terms[3];
        let denom: f64 = terms.iter().map(|t| t.norm()).sum();
        let rel = if denom > 0.0 { f.norm() / denom } else { f.norm() };
        (rel.is_finite() && all_finite(&k)).then_some(Eval { p, k, f, rel })
    }

    /// Newton steps `A_k'Δ + ΔA_k = −F(P_k)` (CARE) or `A_k'ΔA_k − Δ = −F(P_k)` (DARE),
    /// `A_k = A − BK_k`, until the residual stops falling: the best iterate and the step count.
    fn newton(&self, start: Eval) -> (Eval, usize) {
        let (mut cur, mut best, mut steps) = (start.clone(), start, 0);
        while steps < MAX_ITER && cur.rel > 4.0 * f64::EPSILON {
            let acl = self.a - self.b * &cur.k;
            let next = lyapunov_stein(self.time, &acl, &cur.f).and_then(|d| self.eval(&(&cur.p + d)));
            let Some(next) = next else { break };
            steps += 1;
            if next.rel < best.rel {
                best = next.clone();
            }
            if next.rel >= 0.5 * cur.rel && cur.rel < 1e-6 {
                break;
            }
            cur = next;
        }
        (best, steps)
    }

    /// `Ok` if `A − BK` is Hurwitz / Schur stable with a margin of `100 ε max(‖A − BK‖_F, 1)`.
    fn verify_stable(&self, k: &Matrix) -> Result<(), Error> {
        let acl = self.a - self.b * k;
        let margin = 100.0 * f64::EPSILON * acl.norm();
        let reason = match (eigenvalues(&acl), self.time) {
            (None, _) => "the eigenvalues of the closed loop A - BK could not be computed".to_string(),
            (Some(e), Time::Continuous) => match e.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max) {
                max_re if max_re < -margin => return Ok(()),
                max_re => format!("the closed loop A - BK is not Hurwitz (largest real part {max_re:e})"),
            },
            (Some(e), Time::Discrete) => match e.iter().map(|z| z.norm()).fold(0.0, f64::max) {
                rho if rho < 1.0 - margin.max(100.0 * f64::EPSILON) => return Ok(()),
                rho => format!("the closed loop A - BK is not Schur stable (spectral radius {rho})"),
            },
        };
        Err(self.diagnose(&reason))
    }

    /// "Not stabilizable" if the PBH test finds an uncontrollable unstable mode, else
    /// "no stabilizing solution" for `reason`.
    fn diagnose(&self, reason: &str) -> Error {
        let c = self.time == Time::Continuous;
        let why = match unstabilizable_mode(self.a, self.b, self.time) {
            Some((re, im, sigma)) => format!(
                "the pair (A, B) is not stabilizable ({} time): the eigenvalue {re} {} {}i of A is not \
                 strictly stable and is uncontrollable (PBH test: relative smallest singular value of \
                 [A - lambda I, B] {sigma:e})",
                ["discrete", "continuous"][c as usize],
                if im < 0.0 { "-" } else { "+" },
                im.abs()
            ),
            None => format!("no stabilizing solution: {reason}"),
        };
        let what = format!("the {}", ["DARE", "CARE"][c as usize]);
        Error::Design { what, why }
    }
}

/// An error naming the first non-finite entry `name[row, col]`.
fn check_finite(name: &str, m: &Matrix) -> Result<(), Error> {
    let Some(i) = m.iter().position(|v| !v.is_finite()) else {
        return Ok(());
    };
    let entry = format!("{name}[{}, {}]", i % m.nrows(), i / m.nrows());
    Err(Error::param(entry, m[i], "must be finite"))
}

/// `m` row by row, e.g. `[[1.0, 0.0], [0.0, 1.0]]`.
fn rows(m: &Matrix) -> String {
    let v: Vec<Vec<f64>> = m.row_iter().map(|r| r.iter().copied().collect()).collect();
    format!("{v:?}")
}

fn all_finite(m: &Matrix) -> bool {
    m.iter().all(|v| v.is_finite())
}

fn sym(m: &Matrix) -> Matrix {
    (m + m.transpose()) * 0.5
}

/// The symmetric part of `Q` or `R` and its smallest and largest eigenvalue; an error detail if
/// the relative asymmetry exceeds [`SYMMETRY_TOL`] or the eigenvalues cannot be computed.
fn symmetric_eigen_range(m: &Matrix) -> Result<(Matrix, f64, f64), String> {
    let asym = (m - m.transpose()).norm() / m.norm().max(f64::MIN_POSITIVE);
    if asym > SYMMETRY_TOL {
        return Err(format!("not symmetric (relative asymmetry {asym:e})"));
    }
    let s = sym(m);
    let eig = SymmetricEigen::try_new(s.clone(), f64::EPSILON, 1000 + 100 * m.nrows());
    let v = eig.map_or(DVector::from_element(1, f64::NAN), |e| e.eigenvalues);
    let (min, max) = (v.min(), v.max());
    let ok = min.is_finite() && max.is_finite();
    ok.then_some((s, min, max))
        .ok_or_else(|| "its eigenvalues could not be computed".to_string())
}

/// The nearest Hamiltonian matrix: `−J sym(J Z)`, `J = [[0, I], [−I, 0]]`.
fn make_hamiltonian(z: &Matrix) -> Matrix {
    let n = z.nrows() / 2;
    let j_times = |x: &Matrix| -> Matrix { stack![x.rows(n, n); -x.rows(0, n)] };
    -j_times(&sym(&j_times(z)))
}

/// Sign of a Hamiltonian matrix by `Z ← (Z/c + c Z⁻¹)/2` (determinant scaling `c` while steps
/// are large) and the iteration count; `None` on a singular iterate (imaginary eigenvalues).
fn hamiltonian_sign(h: Matrix) -> Option<(Matrix, usize)> {
    let mut z = make_hamiltonian(&h);
    let (mut scaling, mut prev_change) = (true, f64::INFINITY);
    for it in 1..=MAX_ITER {
        let lu = z.clone().lu();
        let c = (lu.u().diagonal().iter().map(|d| d.abs().ln()).sum::<f64>() / z.nrows() as f64).exp();
        let c = Some(c)
            .filter(|c| scaling && c.is_finite() && *c > 0.0)
            .unwrap_or(1.0);
        let znew = Some(make_hamiltonian(&((&z / c + lu.try_inverse()? * c) * 0.5))).filter(all_finite)?;
        let change = (&znew - &z).norm() / znew.norm().max(f64::MIN_POSITIVE);
        z = znew;
        scaling &= change >= 1e-2;
        if change <= 1e-13 || (change < 1e-6 && !scaling && change >= prev_change) {
            return Some((z, it));
        }
        prev_change = change;
    }
    Some((z, MAX_ITER))
}

/// `P` from `(S + I) [I; P] = 0` by least squares (QR), `S` the sign of a `2n × 2n` matrix
/// whose stable invariant subspace is `span [I; P]`.
fn stable_subspace_graph(s: &Matrix) -> Option<Matrix> {
    let n = s.nrows() / 2;
    let m = s + Matrix::identity(2 * n, 2 * n);
    let qr = m.columns(n, n).into_owned().qr();
    let rhs = qr.q().transpose() * -m.columns(0, n);
    let p = qr.r().solve_upper_triangular(&rhs)?;
    all_finite(&p).then(|| sym(&p))
}

/// Solves `A'X + XA + C = 0` (continuous) or `A'XA − X + C = 0` (discrete) for symmetric `C`
/// in the `n² × n²` Kronecker form, `vec(A'XB) = (B' ⊗ A') vec(X)` (fine for small `n`).
fn lyapunov_stein(time: Time, a: &Matrix, c: &Matrix) -> Option<Matrix> {
    let n = a.nrows();
    let (at, id) = (a.transpose(), Matrix::identity(n, n));
    let k = match time {
        Time::Continuous => id.kronecker(&at) + at.kronecker(&id),
        Time::Discrete => at.kronecker(&at) - Matrix::identity(n * n, n * n),
    };
    let rhs = DVector::from_iterator(n * n, c.iter().map(|v| -v));
    let x = k.lu().solve(&rhs)?;
    Some(sym(&Matrix::from_column_slice(n, n, x.as_slice()))).filter(all_finite)
}

/// Eigenvalues of a real square matrix (real Schur form); `None` if not computable.
fn eigenvalues(m: &Matrix) -> Option<Vec<Complex<f64>>> {
    let m = Some(m.clone()).filter(all_finite)?;
    let schur = Schur::try_new(m.clone(), f64::EPSILON, 1000 + 100 * m.nrows())?;
    let e: Vec<_> = schur.complex_eigenvalues().iter().copied().collect();
    let finite = e.iter().all(|z| z.re.is_finite() && z.im.is_finite());
    finite.then_some(e)
}

/// PBH test: `(Re λ, Im λ, σ_min([A − λI, B]) / ‖[A, B]‖_F)` for an eigenvalue `λ` of `A` that
/// is not strictly stable and uncontrollable. Run on `(A, B)/max|entry|` (scale invariant; no
/// overflow in the SVD), eigenvalues from `A / max|A|` (no underflow of `A` against a big `B`).
fn unstabilizable_mode(a: &Matrix, b: &Matrix, time: Time) -> Option<(f64, f64, f64)> {
    let n = a.nrows();
    let unit = |v: f64| if v > 0.0 && v.is_finite() { v } else { 1.0 };
    let (sa, s) = (unit(a.amax()), unit(a.amax().max(b.amax())));
    let eigs = eigenvalues(&(a / sa))?.into_iter().map(|z| z * sa);
    let (a, b) = (a / s, b / s);
    let scale = (a.norm_squared() + b.norm_squared()).sqrt();
    let mut worst: Option<(f64, f64, f64)> = None;
    for lam in eigs.filter(|l| l.re.is_finite() && l.im.is_finite()) {
        let stable = match time {
            Time::Continuous => lam.re < -1e-8 * a.norm() * s,
            Time::Discrete => lam.norm() < 1.0 - 1e-8,
        };
        let lam = lam / s;
        let a_lam = a.map(Complex::from) - DMatrix::identity(n, n) * lam;
        let pbh = stack![a_lam, b.map(Complex::from)];
        let svd = (!stable).then(|| SVD::try_new(pbh, false, false, f64::EPSILON, 1000 + 100 * n));
        let Some(sigma_min) = svd.flatten().map(|svd| svd.singular_values.min()) else {
            continue;
        };
        let rel = if scale > 0.0 { sigma_min / scale } else { 0.0 };
        if rel <= PBH_TOL && worst.is_none_or(|w| rel < w.2) {
            worst = Some((lam.re * s, lam.im * s, rel));
        }
    }
    worst
}
#[cfg(test)]
mod tests {
    use super::*;

    /// Whether `e` is an [`Error::InvalidParameter`] for `name`.
    fn invalid(e: &Error, name: &str) -> bool {
        matches!(e, Error::InvalidParameter { name: n, .. } if n == name)
    }

    /// Whether `e` says that `(A, B)` is not stabilizable.
    fn not_stabilizable(e: &Error) -> bool {
        matches!(e, Error::Design { why, .. } if why.starts_with("the pair (A, B) is not stabilizable"))
    }

    /// xorshift64* pseudo-random numbers (deterministic, no dependency).
    struct Rng(u64);

    impl Rng {
        fn new(seed: u64) -> Self {
            Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
        }
        fn next_u64(&mut self) -> u64 {
            let mut x = self.0;
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            self.0 = x;
            x.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
        /// Uniform in [0, 1).
        fn unit(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
        /// Uniform in [lo, hi).
        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.unit()
        }
        /// Integer in [lo, hi].
        fn int(&mut self, lo: usize, hi: usize) -> usize {
            lo + (self.next_u64() % (hi - lo + 1) as u64) as usize
        }
        /// Approximately standard normal (sum of 12 uniforms).
        fn normal(&mut self) -> f64 {
            (0..12).map(|_| self.unit()).sum::<f64>() - 6.0
        }
        fn matrix(&mut self, r: usize, c: usize) -> DMatrix<f64> {
            DMatrix::from_fn(r, c, |_, _| self.normal())
        }
    }

    fn mat(rows: &[&[f64]]) -> DMatrix<f64> {
        DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
    }

    fn eig(m: &DMatrix<f64>) -> Vec<Complex<f64>> {
        Schur::try_new(m.clone(), f64::EPSILON, 100_000)
            .expect("Schur decomposition in test")
            .complex_eigenvalues()
            .iter()
            .copied()
            .collect()
    }

    fn max_real(m: &DMatrix<f64>) -> f64 {
        eig(m).iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max)
    }

    fn spectral_radius(m: &DMatrix<f64>) -> f64 {
        eig(m).iter().map(|z| z.norm()).fold(0.0, f64::max)
    }

    /// Independent CARE residual (explicit inverse of R).
    fn care_residual(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        p: &DMatrix<f64>,
    ) -> f64 {
        let rinv = r.clone().try_inverse().expect("R invertible");
        let pgp = p * b * &rinv * b.transpose() * p;
        let f = a.transpose() * p + p * a - &pgp + q;
        f.norm() / (2.0 * (a.transpose() * p).norm() + pgp.norm() + q.norm()).max(1e-300)
    }

    /// Independent DARE residual.
    fn dare_residual(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        p: &DMatrix<f64>,
    ) -> f64 {
        let s = (r + b.transpose() * p * b)
            .try_inverse()
            .expect("R + B'PB invertible");
        let atpa = a.transpose() * p * a;
        let term = a.transpose() * p * b * s * b.transpose() * p * a;
        let f = &atpa - p - &term + q;
        f.norm() / (atpa.norm() + p.norm() + term.norm() + q.norm()).max(1e-300)
    }

    /// Checks a solution; returns a description of what is wrong, if anything.
    fn verify(
        time: Time,
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        sol: &RiccatiSolution,
    ) -> Result<f64, String> {
        let p = &sol.p;
        let res = match time {
            Time::Continuous => care_residual(a, b, q, r, p),
            Time::Discrete => dare_residual(a, b, q, r, p),
        };
        let small = res < 1e-9 && sol.residual < 1e-9;
        if !small {
            return Err(format!("residual {res:e} (reported {:e})", sol.residual));
        }
        if (p - p.transpose()).norm() > 1e-12 * p.norm() {
            return Err("P not symmetric".to_string());
        }
        let pmin = SymmetricEigen::new(p.clone())
            .eigenvalues
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        if pmin < -1e-8 * p.norm().max(1.0) {
            return Err(format!("P not PSD (min eigenvalue {pmin:e})"));
        }
        let k_expected = match time {
            Time::Continuous => r.clone().try_inverse().expect("R inv") * b.transpose() * p,
            Time::Discrete => {
                (r + b.transpose() * p * b).try_inverse().expect("S inv") * b.transpose() * p * a
            }
        };
        if (&k_expected - &sol.k).norm() > 1e-7 * k_expected.norm().max(1e-300) {
            return Err("K inconsistent with P".to_string());
        }
        let acl = a - b * &sol.k;
        match time {
            Time::Continuous => {
                let m = max_real(&acl);
                let hurwitz = m < 0.0;
                if !hurwitz {
                    return Err(format!("closed loop not Hurwitz (max Re {m:e})"));
                }
            }
            Time::Discrete => {
                let rho = spectral_radius(&acl);
                let schur = rho < 1.0;
                if !schur {
                    return Err(format!("closed loop not Schur (rho {rho})"));
                }
            }
        }
        Ok(res)
    }

    #[test]
    fn paper_pendulum_gain() {
        let a = mat(&[&[0.0, 1.0], &[-10.0, -2.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let q = DMatrix::identity(2, 2) * 3.0;
        let r = mat(&[&[1.0]]);
        let sol = solve_care(&a, &b, &q, &r).expect("pendulum CARE");
        verify(Time::Continuous, &a, &b, &q, &r, &sol).expect("pendulum solution");
        // Closed form: K = [sqrt(103) - 10, sqrt(7 + 2 k1) - 2].
        let k1 = 103f64.sqrt() - 10.0;
        let k2 = (7.0 + 2.0 * k1).sqrt() - 2.0;
        assert!((sol.k[(0, 0)] - k1).abs() < 1e-12, "{}", sol.k);
        assert!((sol.k[(0, 1)] - k2).abs() < 1e-12, "{}", sol.k);
        assert!((sol.k[(0, 0)] - 0.1489).abs() < 5e-5);
        assert!((sol.k[(0, 1)] - 0.7014).abs() < 5e-5);
        let k = lqr_gain(&a, &b, &q, &r).expect("lqr_gain");
        assert_eq!(k, sol.k);
    }

    fn cart_pole() -> (DMatrix<f64>, DMatrix<f64>) {
        let (g, big_m, m, big_l) = (9.8, 1.0, 0.1, 0.5);
        let l = big_l / 2.0;
        let inertia = m * big_l * big_l / 12.0;
        let d = (m + big_m) * inertia + m * big_m * l * l;
        let a1 = m * (m + big_m) * g * l / d;
        let a2 = -m * m * g * l * l / d;
        let a3 = -m * l / d;
        let a4 = (inertia + m * l * l) / d;
        let a = mat(&[
            &[0.0, 1.0, 0.0, 0.0],
            &[0.0, 0.0, a2, 0.0],
            &[0.0, 0.0, 0.0, 1.0],
            &[0.0, 0.0, a1, 0.0],
        ]);
        let b = mat(&[&[0.0], &[a4], &[0.0], &[a3]]);
        (a, b)
    }

    #[test]
    fn paper_cart_pole_gain() {
        let (a, b) = cart_pole();
        let q = DMatrix::identity(4, 4);
        let r = mat(&[&[1.0]]);
        let sol = solve_care(&a, &b, &q, &r).expect("cart-pole CARE");
        verify(Time::Continuous, &a, &b, &q, &r, &sol).expect("cart-pole solution");
        // The paper prints k = [-28.6767 -5.2444 -1.0000 -2.1569] in the order
        // [theta, theta_dot, x, x_dot]; permuted to [x, x_dot, theta, theta_dot]:
        let paper = [-1.0000, -2.1569, -28.6767, -5.2444];
        println!("cart-pole K (order x, xdot, theta, thetadot) = {}", sol.k);
        for (j, want) in paper.iter().enumerate() {
            assert!(
                (sol.k[(0, j)] - want).abs() < 5e-4,
                "entry {j}: {} vs paper {want}",
                sol.k[(0, j)]
            );
        }
    }

    #[test]
    fn paper_pendulum_discrete_sanity() {
        // Discrete DARE for the Euler-discretised pendulum; compared with a long
        // Riccati difference recursion (value iteration).
        let dt = 0.01;
        let a = mat(&[&[1.0, dt], &[-10.0 * dt, 1.0 - 2.0 * dt]]);
        let b = mat(&[&[0.0], &[dt]]);
        let q = DMatrix::identity(2, 2) * 3.0 * dt;
        let r = mat(&[&[dt]]);
        let sol = solve_dare(&a, &b, &q, &r).expect("pendulum DARE");
        verify(Time::Discrete, &a, &b, &q, &r, &sol).expect("pendulum DARE solution");
        let mut p = q.clone();
        for _ in 0..200_000 {
            let s = (&r + b.transpose() * &p * &b).try_inverse().expect("inv");
            p = a.transpose() * &p * &a - a.transpose() * &p * &b * s * b.transpose() * &p * &a + &q;
        }
        assert!((&p - &sol.p).norm() < 1e-8 * p.norm(), "{p} vs {}", sol.p);
        assert_eq!(dlqr_gain(&a, &b, &q, &r).expect("dlqr_gain"), sol.k);
        // For a small sampling time the discrete gain approaches the continuous one
        // (an ill-conditioned DARE: all closed-loop eigenvalues within 1e-5 of 1).
        let dt = 1e-5;
        let a = mat(&[&[1.0, dt], &[-10.0 * dt, 1.0 - 2.0 * dt]]);
        let b = mat(&[&[0.0], &[dt]]);
        let q = DMatrix::identity(2, 2) * 3.0 * dt;
        let r = mat(&[&[dt]]);
        let sol = solve_dare(&a, &b, &q, &r).expect("pendulum DARE, small dt");
        verify(Time::Discrete, &a, &b, &q, &r, &sol).expect("pendulum DARE solution");
        println!("pendulum dlqr K (dt = 1e-5) = {}", sol.k);
        assert!((sol.k[(0, 0)] - 0.1489).abs() < 1e-3, "{}", sol.k);
        assert!((sol.k[(0, 1)] - 0.7014).abs() < 1e-3, "{}", sol.k);
    }

    /// Random PSD matrix C'C with C of size p x n.
    fn random_psd(rng: &mut Rng, n: usize, p: usize) -> DMatrix<f64> {
        let c = rng.matrix(p, n);
        c.transpose() * c
    }

    fn random_pd(rng: &mut Rng, m: usize) -> DMatrix<f64> {
        random_psd(rng, m, m) + DMatrix::identity(m, m) * rng.uniform(0.05, 1.0)
    }

    /// Random well-conditioned similarity transform.
    fn random_similarity(rng: &mut Rng, n: usize) -> (DMatrix<f64>, DMatrix<f64>) {
        let v = DMatrix::identity(n, n) + rng.matrix(n, n) * 0.3;
        let vinv = v.clone().try_inverse().expect("similarity invertible");
        (v, vinv)
    }

    /// Block-diagonal matrix of 2x2 blocks from `block(rng)` plus a real eigenvalue when `n`
    /// is odd.
    fn block_diag(
        rng: &mut Rng,
        n: usize,
        mut block: impl FnMut(&mut Rng) -> [f64; 4],
        real: f64,
    ) -> DMatrix<f64> {
        let mut a = DMatrix::zeros(n, n);
        let mut i = 0;
        while i + 1 < n {
            let [p, q, r, s] = block(rng);
            a[(i, i)] = p;
            a[(i, i + 1)] = q;
            a[(i + 1, i)] = r;
            a[(i + 1, i + 1)] = s;
            i += 2;
        }
        if i < n {
            a[(i, i)] = real;
        }
        a
    }

    type Case = (String, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>);

    /// A random stabilizable problem of one of several kinds.
    fn random_case(rng: &mut Rng, idx: usize, time: Time) -> Case {
        let n = rng.int(1, 8);
        let m = rng.int(1, 3);
        let kind = idx % 7;
        let b = rng.matrix(n, m);
        let r = random_pd(rng, m);
        let p_rank = rng.int(1, n);
        let q = random_psd(rng, n, p_rank);
        let (v, vinv) = random_similarity(rng, n);
        let disc = time == Time::Discrete;
        let (name, a, b, q, r) = match kind {
            0 => {
                let scale = 10f64.powf(rng.uniform(-1.0, 1.0));
                let a = rng.matrix(n, n) * if disc { 0.4 } else { scale };
                ("generic", a, b, q, r)
            }
            1 => {
                // Badly scaled: consistent diagonal state scaling over 6 decades, plus
                // scaled inputs and input weights.
                let t: Vec<f64> = (0..n).map(|_| 10f64.powf(rng.uniform(-3.0, 3.0))).collect();
                let a0 = rng.matrix(n, n) * if disc { 0.4 } else { 1.0 };
                let a = DMatrix::from_fn(n, n, |i, j| t[i] * a0[(i, j)] / t[j]);
                let bs = 10f64.powf(rng.uniform(-2.0, 2.0));
                let b = DMatrix::from_fn(n, m, |i, j| t[i] * b[(i, j)] * bs);
                let q = DMatrix::from_fn(n, n, |i, j| q[(i, j)] / (t[i] * t[j]));
                let r = r * 10f64.powf(rng.uniform(-3.0, 3.0));
                ("badly scaled", a, b, q, r)
            }
            2 => {
                // Lightly damped oscillators (damping ratio 1e-6 .. 1e-2).
                let a0 = block_diag(
                    rng,
                    n,
                    |rng| {
                        let zeta = 10f64.powf(rng.uniform(-6.0, -2.0));
                        let w = 10f64.powf(rng.uniform(-1.0, 1.0));
                        if disc {
                            let th = rng.uniform(0.05, 3.0);
                            let rad = 1.0 - zeta;
                            [rad * th.cos(), -rad * th.sin(), rad * th.sin(), rad * th.cos()]
                        } else {
                            [-zeta * w, w, -w, -zeta * w]
                        }
                    },
                    if disc { 0.999 } else { -1e-3 },
                );
                let a = &v * a0 * &vinv;
                let q = q + DMatrix::identity(n, n) * 0.01;
                ("lightly damped", a, b, q, r)
            }
            3 => {
                // Marginally stable A: eigenvalues exactly on the stability boundary
                // (rotation generators / orthogonal matrices), stabilizable through B.
                let a0 = block_diag(
                    rng,
                    n,
                    |rng| {
                        let w = 10f64.powf(rng.uniform(-1.0, 1.0));
                        if disc {
                            let th = rng.uniform(0.05, 3.0);
                            [th.cos(), -th.sin(), th.sin(), th.cos()]
                        } else {
                            [0.0, w, -w, 0.0]
                        }
                    },
                    if disc { 1.0 } else { 0.0 },
                );
                let a = &v * a0 * &vinv;
                let q = q + DMatrix::identity(n, n);
                ("marginal (boundary eigenvalues)", a, b, q, r)
            }
            4 => {
                // Chain of integrators (Jordan block on the stability boundary), single
                // actuated end; Q of rank one on the first state.
                let mut a = DMatrix::identity(n, n) * if disc { 1.0 } else { 0.0 };
                for i in 0..n.saturating_sub(1) {
                    a[(i, i + 1)] = 1.0;
                }
                let mut b1 = DMatrix::zeros(n, m);
                b1[(n - 1, 0)] = 1.0;
                let b = b1 + b * 0.01;
                let mut q = DMatrix::zeros(n, n);
                q[(0, 0)] = 1.0;
                ("integrator chain", a, b, q, r)
            }
            5 => {
                // Q = 0 (not detectable): the stabilizing solution mirrors the unstable
                // eigenvalues. A without boundary eigenvalues.
                let a = rng.matrix(n, n) * if disc { 0.6 } else { 1.0 };
                let q = DMatrix::zeros(n, n);
                ("Q = 0", a, b, q, r)
            }
            _ => {
                // Strongly unstable A.
                let a = if disc {
                    rng.matrix(n, n) * 0.5 + DMatrix::identity(n, n) * 1.5
                } else {
                    rng.matrix(n, n) + DMatrix::identity(n, n) * 3.0
                };
                ("unstable", a, b, q, r)
            }
        };
        (format!("#{idx} {name} n={n} m={m}"), a, b, q, r)
    }

    fn run_random(time: Time, count: usize) {
        let mut rng = Rng::new(match time {
            Time::Continuous => 20_240_601,
            Time::Discrete => 77_777,
        });
        let mut failures = Vec::new();
        let mut worst: f64 = 0.0;
        let mut skipped = 0;
        for idx in 0..count {
            let (name, a, b, q, r) = random_case(&mut rng, idx, time);
            // Q = 0 cases with A (numerically) on the stability boundary have no
            // stabilizing solution; skip those (measure-zero) draws.
            if q.norm() == 0.0 {
                let e = eig(&a);
                let near = match time {
                    Time::Continuous => e.iter().any(|z| z.re.abs() < 1e-3),
                    Time::Discrete => e.iter().any(|z| (z.norm() - 1.0).abs() < 1e-3),
                };
                if near {
                    skipped += 1;
                    continue;
                }
            }
            let result = match time {
                Time::Continuous => solve_care(&a, &b, &q, &r),
                Time::Discrete => solve_dare(&a, &b, &q, &r),
            };
            match result {
                Ok(sol) => match verify(time, &a, &b, &q, &r, &sol) {
                    Ok(res) => worst = worst.max(res),
                    Err(e) => failures.push(format!("{name}: {e}")),
                },
                Err(e) => failures.push(format!("{name}: error {e}")),
            }
        }
        println!(
            "{:?}: {count} cases, {skipped} skipped, worst residual {worst:e}",
            time
        );
        assert!(
            failures.is_empty(),
            "{} failures:\n{}",
            failures.len(),
            failures.join("\n")
        );
    }

    #[test]
    fn random_care_systems() {
        run_random(Time::Continuous, 210);
    }

    #[test]
    fn random_dare_systems() {
        run_random(Time::Discrete, 210);
    }

    #[test]
    fn larger_systems_are_solved() {
        let mut rng = Rng::new(5);
        for n in [17, 24] {
            let a = rng.matrix(n, n) * (1.0 / (n as f64).sqrt());
            let b = rng.matrix(n, 2);
            let q = random_psd(&mut rng, n, n);
            let r = random_pd(&mut rng, 2);
            let sol = solve_care(&a, &b, &q, &r).expect("large CARE");
            verify(Time::Continuous, &a, &b, &q, &r, &sol).expect("large CARE solution");
            let sol = solve_dare(&a, &b, &q, &r).expect("large DARE");
            verify(Time::Discrete, &a, &b, &q, &r, &sol).expect("large DARE solution");
        }
    }

    #[test]
    fn lyapunov_and_stein_solvers_are_accurate() {
        let mut rng = Rng::new(11);
        for n in 1..=6 {
            let c = random_psd(&mut rng, n, n);
            let a = rng.matrix(n, n) - DMatrix::identity(n, n) * 4.0;
            let x = lyapunov_stein(Time::Continuous, &a, &c).expect("Lyapunov");
            let res = a.transpose() * &x + &x * &a + &c;
            assert!(res.norm() < 1e-12 * c.norm(), "{res}");
            let a = rng.matrix(n, n) * (0.3 / (n as f64).sqrt());
            let y = lyapunov_stein(Time::Discrete, &a, &c).expect("Stein");
            let res = a.transpose() * &y * &a - &y + &c;
            assert!(res.norm() < 1e-12 * c.norm(), "{res}");
        }
    }

    #[test]
    fn unstabilizable_pair_is_reported() {
        let a = mat(&[&[1.0, 0.0], &[0.0, 2.0]]);
        let b = mat(&[&[1.0], &[0.0]]);
        let q = DMatrix::identity(2, 2);
        let r = mat(&[&[1.0]]);
        for time in [Time::Continuous, Time::Discrete] {
            let err = match time {
                Time::Continuous => solve_care(&a, &b, &q, &r),
                Time::Discrete => solve_dare(&a, &b, &q, &r),
            }
            .expect_err("unstabilizable");
            assert!(not_stabilizable(&err), "{time:?}: unexpected {err:?}");
            let (re, im, _) = unstabilizable_mode(&a, &b, time).expect("PBH finds the mode");
            assert!((re - 2.0).abs() < 1e-12 && im == 0.0, "{err}");
            assert!(err.to_string().contains("the eigenvalue 2 + 0i of A"), "{err}");
        }
        // Uncontrollable mode exactly on the boundary.
        let a = mat(&[&[0.0, 0.0], &[0.0, -1.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let err = solve_care(&a, &b, &q, &r).expect_err("marginal uncontrollable");
        assert!(not_stabilizable(&err), "{err:?}");
        let a = mat(&[&[1.0, 0.0], &[0.0, 0.5]]);
        let err = solve_dare(&a, &b, &q, &r).expect_err("marginal uncontrollable");
        assert!(not_stabilizable(&err), "{err:?}");
        // B = 0 with an unstable A.
        let a = mat(&[&[0.5]]);
        let b0 = mat(&[&[0.0]]);
        let q1 = mat(&[&[1.0]]);
        let err = solve_care(&a, &b0, &q1, &r).expect_err("B = 0");
        assert!(not_stabilizable(&err), "{err:?}");
        // B = 0 with a stable A is fine: P solves the Lyapunov equation, K = 0.
        let a = mat(&[&[-0.5]]);
        let sol = solve_care(&a, &b0, &q1, &r).expect("stable A, B = 0");
        assert!((sol.p[(0, 0)] - 1.0).abs() < 1e-14 && sol.k[(0, 0)] == 0.0);
    }

    #[test]
    fn boundary_modes_unobservable_from_q_have_no_stabilizing_solution() {
        let r = mat(&[&[1.0]]);
        let q = DMatrix::zeros(2, 2);
        let b = mat(&[&[0.0], &[1.0]]);
        // Undamped oscillator, Q = 0: Hamiltonian eigenvalues ±i.
        let a = mat(&[&[0.0, 1.0], &[-1.0, 0.0]]);
        let err = solve_care(&a, &b, &q, &r).expect_err("no stabilizing CARE solution");
        assert!(
            matches!(&err, Error::Design { what, why } if what == "the CARE" && why.starts_with("no stabilizing solution")),
            "{err:?}"
        );
        // Rotation, Q = 0: symplectic eigenvalues on the unit circle.
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let a = mat(&[&[c, -s], &[s, c]]);
        let err = solve_dare(&a, &b, &q, &r).expect_err("no stabilizing DARE solution");
        assert!(
            matches!(&err, Error::Design { what, why } if what == "the DARE" && why.starts_with("no stabilizing solution")),
            "{err:?}"
        );
    }

    #[test]
    fn invalid_weights_are_rejected() {
        let a = mat(&[&[0.0, 1.0], &[-10.0, -2.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let q = DMatrix::identity(2, 2);
        for r in [mat(&[&[-1.0]]), mat(&[&[0.0]]), mat(&[&[1e-300 * 0.0]])] {
            let err = solve_care(&a, &b, &q, &r).expect_err("R not PD");
            assert!(invalid(&err, "R"), "{err:?}");
            let err = solve_dare(&a, &b, &q, &r).expect_err("R not PD");
            assert!(invalid(&err, "R"), "{err:?}");
        }
        let b2 = DMatrix::identity(2, 2);
        let r_indef = mat(&[&[1.0, 2.0], &[2.0, 1.0]]);
        let err = solve_care(&a, &b2, &q, &r_indef).expect_err("R indefinite");
        assert!(err
            .to_string()
            .starts_with("R = [[1.0, 2.0], [2.0, 1.0]] is invalid: must be positive definite"));
        let r_asym = mat(&[&[1.0, 0.5], &[0.0, 1.0]]);
        let err = solve_care(&a, &b2, &q, &r_asym).expect_err("R asymmetric");
        assert!(err.to_string().contains("not symmetric"), "{err}");

        let r = mat(&[&[1.0]]);
        let q_indef = mat(&[&[1.0, 0.0], &[0.0, -1e-3]]);
        let err = solve_care(&a, &b, &q_indef, &r).expect_err("Q indefinite");
        assert!(invalid(&err, "Q"), "{err:?}");
        let err = solve_dare(&a, &b, &q_indef, &r).expect_err("Q indefinite");
        assert!(invalid(&err, "Q"), "{err:?}");
        let q_asym = mat(&[&[1.0, 1.0], &[0.0, 1.0]]);
        let err = solve_care(&a, &b, &q_asym, &r).expect_err("Q asymmetric");
        assert!(invalid(&err, "Q"), "{err:?}");
        // Rounding-level indefiniteness and asymmetry are tolerated.
        let q_round = mat(&[&[1.0, 1e-17], &[0.0, -1e-14]]);
        solve_care(&a, &b, &q_round, &r).expect("Q PSD up to rounding");
        // Q = 0 is allowed.
        solve_care(&a, &b, &DMatrix::zeros(2, 2), &r).expect("Q = 0");
    }

    #[test]
    fn non_finite_entries_are_rejected() {
        let a = mat(&[&[0.0, 1.0], &[-10.0, -2.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let q = DMatrix::identity(2, 2);
        let r = mat(&[&[1.0]]);
        let mut a_nan = a.clone();
        a_nan[(1, 0)] = f64::NAN;
        assert!(invalid(&solve_care(&a_nan, &b, &q, &r).unwrap_err(), "A[1, 0]"));
        let mut b_inf = b.clone();
        b_inf[(0, 0)] = f64::INFINITY;
        assert!(invalid(&solve_dare(&a, &b_inf, &q, &r).unwrap_err(), "B[0, 0]"));
        let mut q_nan = q.clone();
        q_nan[(0, 1)] = f64::NAN;
        assert!(invalid(&solve_care(&a, &b, &q_nan, &r).unwrap_err(), "Q[0, 1]"));
        let r_nan = mat(&[&[f64::NAN]]);
        let err = solve_dare(&a, &b, &q, &r_nan).unwrap_err();
        assert!(invalid(&err, "R[0, 0]"));
        assert_eq!(err.to_string(), "R[0, 0] = NaN is invalid: must be finite");
        // Huge (finite) data overflow internally: an error, not a panic.
        let big = mat(&[&[1e300, 1e300], &[-1e300, 1e300]]);
        assert!(solve_care(&big, &b, &q, &r).is_err());
        assert!(solve_dare(&big, &b, &q, &r).is_err());
    }

    #[test]
    fn wrong_shapes_are_rejected() {
        let a = mat(&[&[0.0, 1.0], &[-10.0, -2.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let q = DMatrix::identity(2, 2);
        let r = mat(&[&[1.0]]);
        let e = DMatrix::<f64>::zeros(0, 0);
        let shape = |res: Result<RiccatiSolution, Error>, name: &str| match res {
            Err(Error::Shape { name: got, .. }) => assert_eq!(got, format!("matrix {name}")),
            other => panic!("expected shape error for {name}, got {other:?}"),
        };
        shape(solve_care(&e, &b, &q, &r), "A");
        shape(solve_dare(&e, &DMatrix::zeros(0, 1), &e, &r), "A");
        shape(solve_care(&DMatrix::zeros(2, 3), &b, &q, &r), "A");
        shape(solve_care(&a, &DMatrix::zeros(3, 1), &q, &r), "B");
        shape(solve_care(&a, &DMatrix::zeros(2, 0), &q, &e), "B");
        shape(solve_dare(&a, &b, &DMatrix::identity(3, 3), &r), "Q");
        shape(solve_care(&a, &b, &q, &DMatrix::identity(2, 2)), "R");
        shape(solve_dare(&a, &b, &q, &e), "R");
        let err = solve_care(&a, &b, &q, &DMatrix::identity(2, 2)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "matrix R has the wrong shape: expected 1x1, got 2x2"
        );
        let err = solve_care(&e, &b, &q, &r).unwrap_err();
        assert_eq!(
            err.to_string(),
            "matrix A has the wrong shape: expected n x n with n >= 1, got 0x0"
        );
        assert!(lqr_gain(&a, &b, &q, &e).is_err());
        assert!(dlqr_gain(&a, &b, &q, &e).is_err());
    }

    #[test]
    fn garbage_inputs_never_panic() {
        // Extreme scales, zero and rank-deficient data, random signs: every call must return
        // (any verified solution or an error), never panic or hang.
        let mut rng = Rng::new(4242);
        let mut solved = 0;
        for idx in 0..300 {
            let n = rng.int(1, 5);
            let m = rng.int(1, 3);
            let pick = |rng: &mut Rng, r: usize, c: usize| -> DMatrix<f64> {
                match rng.int(0, 5) {
                    0 => DMatrix::zeros(r, c),
                    1 => rng.matrix(r, c) * 10f64.powf(rng.uniform(-150.0, 150.0)),
                    2 => DMatrix::from_fn(r, c, |_, _| rng.int(0, 2) as f64 - 1.0),
                    3 => DMatrix::from_element(r, c, 1.0),
                    _ => rng.matrix(r, c),
                }
            };
            let a = pick(&mut rng, n, n);
            let b = pick(&mut rng, n, m);
            let q0 = pick(&mut rng, n, n);
            let q = if idx % 3 == 0 { q0 } else { &q0 * q0.transpose() };
            let r0 = pick(&mut rng, m, m);
            let r = if idx % 4 == 0 { r0 } else { &r0 * r0.transpose() };
            for time in [Time::Continuous, Time::Discrete] {
                let res = match time {
                    Time::Continuous => solve_care(&a, &b, &q, &r),
                    Time::Discrete => solve_dare(&a, &b, &q, &r),
                };
                if let Ok(sol) = res {
                    assert!(sol.residual <= ACCEPT_RESIDUAL);
                    assert!(all_finite(&sol.p) && all_finite(&sol.k));
                    solved += 1;
                }
            }
        }
        println!("garbage inputs: {solved} of 600 solved");
    }

    #[test]
    fn scalar_cases_match_closed_form() {
        // CARE, n = m = 1: 2 a p − p² b²/r + q = 0 → p = r (a + sqrt(a² + b² q / r)) / b².
        for (a, b, q, r) in [
            (1.0, 1.0, 1.0, 1.0),
            (-3.0, 0.5, 2.0, 0.1),
            (1e3, 1e-2, 1e-4, 1e2),
        ] {
            let sol =
                solve_care(&mat(&[&[a]]), &mat(&[&[b]]), &mat(&[&[q]]), &mat(&[&[r]])).expect("scalar CARE");
            let p = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
            assert!((sol.p[(0, 0)] - p).abs() <= 1e-12 * p.abs(), "{} vs {p}", sol.p);
        }
        // DARE, n = m = 1, a = 2, b = 1, q = 0, r = 1: p = a² p − a² p² / (1 + p)
        // → p = a² − 1 = 3.
        let sol = solve_dare(&mat(&[&[2.0]]), &mat(&[&[1.0]]), &mat(&[&[0.0]]), &mat(&[&[1.0]]))
            .expect("scalar DARE");
        assert!((sol.p[(0, 0)] - 3.0).abs() < 1e-13, "{}", sol.p);
    }

    #[test]
    fn pbh_test_survives_extreme_finite_data() {
        // The fuzzer's `lqr-pbh-svd-nan-panic`: entries near f64::MAX made
        // nalgebra's SVD panic on a NaN singular value. The scaled test must
        // return (a panic fails this test: it is not caught here, as the LQR
        // solvers' `guarded` would) and, with B = 0, find the unstable mode.
        let vals = [2.2e-16, 1e308, 1e38];
        let a = DMatrix::from_fn(4, 4, |i, j| vals[(4 * i + j) % 3]);
        let b = DMatrix::<f64>::zeros(4, 2);
        let mode = unstabilizable_mode(&a, &b, Time::Continuous);
        let (re, _, rel) = mode.expect("B = 0: an unstable mode is unstabilizable");
        assert!(re.is_finite() && re >= 0.0 && rel <= PBH_TOL, "{mode:?}");
    }

    #[test]
    fn pbh_test_is_scale_invariant_in_both_times() {
        // A rotation block 0.3 ± 1.0i (|λ| = 1.044, unstable in both times), not
        // reached by B, and a stable mode reached by B. The verdict and the
        // reported eigenvalue must not depend on the scale of A or of B.
        let a0 = DMatrix::from_row_slice(3, 3, &[0.3, -1.0, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, -0.5]);
        for time in [Time::Continuous, Time::Discrete] {
            for (ka, kb) in [(1.0, 1.0), (1.0, 1e200), (1.0, 1e-200), (1e-150, 1.0)] {
                let a = &a0 * ka;
                let b = DMatrix::from_column_slice(3, 1, &[0.0, 0.0, kb]);
                let got = unstabilizable_mode(&a, &b, time);
                let unstable = match time {
                    Time::Continuous => true,                   // Re λ = 0.3 ka > 0
                    Time::Discrete => 1.044 * ka >= 1.0 - 1e-8, // |λ| = 1.044 ka
                };
                if !unstable {
                    assert_eq!(got, None, "{time:?} ka={ka} kb={kb}");
                    continue;
                }
                let (re, im, _) = got.unwrap_or_else(|| panic!("{time:?} ka={ka} kb={kb}: not found"));
                assert!(
                    (re - 0.3 * ka).abs() <= 1e-9 * ka,
                    "{time:?} ka={ka} kb={kb}: re {re}"
                );
                assert!(
                    (im.abs() - ka).abs() <= 1e-9 * ka,
                    "{time:?} ka={ka} kb={kb}: im {im}"
                );
            }
        }
    }
}
