//! Linear-quadratic regulator design: continuous and discrete algebraic Riccati equations.
//!
//! # Equations
//!
//! * Continuous time (the OASMC paper's eq. 21, the CARE):
//!   `A'P + PA − P B R⁻¹ B' P + Q = 0`, with the state feedback `u = −K x`,
//!   `K = R⁻¹ B' P` (the paper's eq. 20). The *stabilizing* solution `P = P' ⪰ 0` is the
//!   one for which `A − BK` is Hurwitz (all eigenvalues in the open left half plane).
//! * Discrete time (the DARE):
//!   `P = A'PA − A'PB (R + B'PB)⁻¹ B'PA + Q`, with `u[k] = −K x[k]`,
//!   `K = (R + B'PB)⁻¹ B'PA`. The stabilizing solution makes `A − BK` Schur stable
//!   (all eigenvalues strictly inside the unit circle).
//!
//! Requirements on the data: `A` is `n × n` with `n ≥ 1`, `B` is `n × m` with `m ≥ 1`,
//! `Q` is `n × n` symmetric positive semidefinite, `R` is `m × m` symmetric positive
//! definite, all entries finite. A stabilizing solution then exists exactly when `(A, B)` is
//! stabilizable and the Hamiltonian matrix (continuous) / symplectic pencil (discrete) has
//! no eigenvalues on the imaginary axis / unit circle (e.g. guaranteed when `(Q, A)` is
//! detectable). Detectability itself is *not* required: e.g. `Q = 0` with an unstable `A`
//! is fine as long as `A` has no eigenvalues on the stability boundary.
//!
//! # Methods
//!
//! * **CARE**: matrix sign function of the Hamiltonian
//!   `H = [[A, −BR⁻¹B'], [−Q, −A']]` by the Newton iteration
//!   `Z ← (Z/c + c Z⁻¹)/2` with Byers' determinant scaling `c = |det Z|^{1/2n}`
//!   (switched off near convergence), re-imposing the Hamiltonian structure (`JZ`
//!   symmetric) after every step. `P` is the least-squares (QR) solution of
//!   `(sign(H) + I) [I; P] = 0`. Before the sign iteration `Q` and `BR⁻¹B'` are scaled to
//!   equal norm (`P` scales accordingly).
//! * **DARE**: structure-preserving doubling algorithm (SDA, Chu–Fan–Lin) on
//!   `P = A'P(I + GP)⁻¹A + Q`, `G = BR⁻¹B'`; if SDA does not produce a stabilizing
//!   solution (it needs detectability of `(Q, A)`), the matrix sign function of the
//!   Cayley transform `(L + M)⁻¹(L − M)` of the symplectic pencil
//!   `L − λM = [[A, 0], [−Q, I]] − λ [[I, G], [0, A']]` (a Hamiltonian matrix whose stable
//!   invariant subspace is the stable deflating subspace of the pencil) is used instead.
//! * Both are then refined by Newton's method on the Riccati residual in
//!   defect-correction form (Newton–Kleinman for the CARE: `A_k'Δ + ΔA_k = −F(P_k)`;
//!   Hewer for the DARE: `A_k'ΔA_k − Δ = −F(P_k)`, with `A_k = A − BK_k`) until the
//!   relative residual stops decreasing.
//! * The Lyapunov / Stein equations of the Newton steps are solved directly through their
//!   Kronecker (vectorised, `n² × n²`) form with an LU factorisation for `n ≤ 16`
//!   (O(n⁶) work, about 6 Mflop at `n = 16`); for larger `n` by the scaled sign-function
//!   iteration (Roberts) for Lyapunov and the squared Smith iteration for Stein equations
//!   (O(n³) per iteration).
//! * The result is accepted only if the closed loop is verified Hurwitz / Schur stable
//!   (eigenvalues of the balanced closed-loop matrix, with a margin of `100 ε ‖A − BK‖_F`)
//!   and the relative residual is at most `1e-8`. On failure a PBH test
//!   (`rank [A − λI, B] < n` for an eigenvalue `λ` of `A` that is not strictly stable)
//!   decides between [`LqrError::NotStabilizable`] and [`LqrError::NoStabilizingSolution`].
//!
//! # Limits
//!
//! Dense algorithms only (all matrices are `DMatrix<f64>`); meant for the small systems of
//! the OASMC plants (n ≲ 50; costs grow as O(n³) per iteration, memory as O(n²)). Problems
//! whose Hamiltonian / symplectic eigenvalues are extremely close to the stability boundary
//! (closed-loop eigenvalues within ~1e-8 relative of it) converge slowly or not at all and
//! are reported as errors rather than answered inaccurately. Nothing in this module panics
//! for any input: every decomposition that can fail is checked and turned into an error.
//!
//! The reported `residual` is the relative Frobenius residual
//! `‖F(P)‖_F / (‖A'P‖_F + ‖PA‖_F + ‖PBR⁻¹B'P‖_F + ‖Q‖_F)` for the CARE and
//! `‖F(P)‖_F / (‖A'PA‖_F + ‖P‖_F + ‖A'PB(R + B'PB)⁻¹B'PA‖_F + ‖Q‖_F)` for the DARE,
//! where `F(P)` is the left-hand side minus the right-hand side of the equation
//! (0 if the denominator is 0).

use nalgebra::{Cholesky, Complex, DMatrix, DVector, Dyn, Schur, SymmetricEigen, SVD};

/// Relative tolerance for the symmetry of `Q` and `R`: `‖X − X'‖_F ≤ 1e-10 ‖X‖_F`.
const SYMMETRY_TOL: f64 = 1e-10;
/// `Q` is accepted as positive semidefinite if `λ_min(Q) ≥ −1e-10 ‖Q‖₂`.
const PSD_TOL: f64 = 1e-10;
/// Largest relative residual of an accepted solution.
const ACCEPT_RESIDUAL: f64 = 1e-8;
/// Newton refinement stops once the relative residual is below this.
const NEWTON_TARGET: f64 = 4.0 * f64::EPSILON;
/// Maximum number of Newton refinement steps.
const MAX_NEWTON: usize = 50;
/// Maximum number of matrix sign iterations.
const MAX_SIGN_ITER: usize = 100;
/// Maximum number of SDA doubling steps.
const MAX_SDA_ITER: usize = 100;
/// Largest state dimension for which Lyapunov / Stein equations are solved in Kronecker form.
const KRON_MAX_N: usize = 16;
/// Margin (relative to `‖A − BK‖_F`) by which closed-loop eigenvalues must be stable.
const STABILITY_MARGIN: f64 = 100.0 * f64::EPSILON;
/// Relative tolerance of the PBH test used to diagnose an unstabilizable pair.
const PBH_TOL: f64 = 1e-7;

/// Solution of an algebraic Riccati equation together with the optimal gain.
#[derive(Debug, Clone)]
pub struct RiccatiSolution {
    /// The stabilizing solution `P` (symmetric positive semidefinite, `n × n`).
    pub p: DMatrix<f64>,
    /// The optimal state-feedback gain (`m × n`) for `u = −K x`: `K = R⁻¹B'P` (continuous,
    /// eq. 20) or `K = (R + B'PB)⁻¹B'PA` (discrete).
    pub k: DMatrix<f64>,
    /// Relative Frobenius residual of the Riccati equation at `P` (see the module docs).
    pub residual: f64,
    /// Total iterations: sign-function / doubling iterations plus Newton refinement steps.
    pub iterations: usize,
}

/// Why an LQR / Riccati problem could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LqrError {
    /// A matrix has the wrong shape (this includes empty matrices).
    #[error("matrix {matrix} has shape {rows}x{cols}, expected {expected}")]
    Shape {
        /// Which matrix: "A", "B", "Q" or "R".
        matrix: &'static str,
        /// The expected shape, e.g. "2x2" or "n x n with n >= 1".
        expected: String,
        /// Rows of the given matrix.
        rows: usize,
        /// Columns of the given matrix.
        cols: usize,
    },
    /// A matrix contains NaN or an infinity (or, for the matrix named "B R^-1 B'", the
    /// finite data overflow when forming it).
    #[error("matrix {matrix} has a non-finite entry at ({row}, {col})")]
    NonFinite {
        /// Which matrix: "A", "B", "Q" or "R".
        matrix: &'static str,
        /// Row of the first non-finite entry.
        row: usize,
        /// Column of the first non-finite entry.
        col: usize,
    },
    /// `R` is not symmetric positive definite.
    #[error("R is not symmetric positive definite: {detail}")]
    RNotPositiveDefinite {
        /// What exactly is wrong.
        detail: String,
    },
    /// `Q` is not symmetric positive semidefinite.
    #[error("Q is not symmetric positive semidefinite: {detail}")]
    QNotPositiveSemidefinite {
        /// What exactly is wrong.
        detail: String,
    },
    /// `(A, B)` is not stabilizable: an eigenvalue of `A` that is not strictly stable is
    /// uncontrollable (PBH test).
    #[error(
        "the pair (A, B) is not stabilizable ({time} time): the eigenvalue {re} {sign} {im_abs}i \
         of A is not strictly stable and is uncontrollable (PBH test: smallest singular value \
         of [A - lambda I, B] is {sigma:e} relative to its norm)",
        sign = if *im < 0.0 { "-" } else { "+" },
        im_abs = im.abs()
    )]
    NotStabilizable {
        /// "continuous" or "discrete".
        time: &'static str,
        /// Real part of the offending eigenvalue of `A`.
        re: f64,
        /// Imaginary part of the offending eigenvalue of `A`.
        im: f64,
        /// Relative smallest singular value of `[A − λI, B]`.
        sigma: f64,
    },
    /// No stabilizing solution was found although no uncontrollable unstable mode was
    /// detected (typically Hamiltonian / symplectic eigenvalues on the stability boundary,
    /// e.g. an undamped mode of `A` unobservable from `Q`).
    #[error("no stabilizing solution of the {equation}: {reason}")]
    NoStabilizingSolution {
        /// "CARE" or "DARE".
        equation: &'static str,
        /// What failed.
        reason: String,
    },
    /// A stabilizing candidate was found but its residual is too large.
    #[error(
        "{method} did not converge: relative residual {residual:e} after {iterations} \
         iterations (tolerance {tolerance:e})"
    )]
    NotConverged {
        /// The method that failed.
        method: &'static str,
        /// Iterations performed.
        iterations: usize,
        /// The relative residual reached.
        residual: f64,
        /// The relative residual required.
        tolerance: f64,
    },
}

/// Continuous or discrete time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Time {
    Continuous,
    Discrete,
}

impl Time {
    fn name(self) -> &'static str {
        match self {
            Time::Continuous => "continuous",
            Time::Discrete => "discrete",
        }
    }

    fn equation(self) -> &'static str {
        match self {
            Time::Continuous => "CARE",
            Time::Discrete => "DARE",
        }
    }
}

/// Validated problem data.
struct Problem {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    /// Symmetrised `Q`.
    q: DMatrix<f64>,
    /// Symmetrised `R`.
    r: DMatrix<f64>,
    /// Lower Cholesky factor of `R`.
    r_chol_l: DMatrix<f64>,
    /// `G = B R⁻¹ B'` (symmetric positive semidefinite).
    g: DMatrix<f64>,
    n: usize,
}

/// A candidate solution with its residual.
#[derive(Clone)]
struct Eval {
    p: DMatrix<f64>,
    k: DMatrix<f64>,
    /// Residual matrix `F(P)`.
    f: DMatrix<f64>,
    /// Relative residual.
    rel: f64,
}

/// Solves the continuous algebraic Riccati equation (the OASMC paper's eq. 21)
/// `A'P + PA − P B R⁻¹ B' P + Q = 0` for its stabilizing solution and returns `P`, the
/// gain `K = R⁻¹ B' P` (eq. 20, control law `u = −Kx`, `A − BK` Hurwitz), the relative
/// residual and the iteration count.
///
/// Method: scaled Hamiltonian matrix sign function followed by Newton–Kleinman refinement
/// (see the module documentation for details and limits).
///
/// # Errors
///
/// [`LqrError::Shape`] / [`LqrError::NonFinite`] for bad input, [`LqrError::RNotPositiveDefinite`],
/// [`LqrError::QNotPositiveSemidefinite`], [`LqrError::NotStabilizable`] if `(A, B)` has an
/// uncontrollable mode with `Re λ ≥ 0`, [`LqrError::NoStabilizingSolution`] if no
/// stabilizing solution exists or was found, [`LqrError::NotConverged`] if the residual
/// could not be made small.
pub fn solve_care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<RiccatiSolution, LqrError> {
    guarded("CARE", || solve_care_inner(a, b, q, r))
}

/// Runs a solver, turning a panic inside nalgebra's decompositions (they
/// panic, e.g., on a NaN singular value when finite but extreme data overflow
/// inside an iteration) into [`LqrError::NotConverged`]: nothing panics out of
/// this module.
fn guarded(
    method: &'static str,
    f: impl FnOnce() -> Result<RiccatiSolution, LqrError>,
) -> Result<RiccatiSolution, LqrError> {
    // (The panic hook still prints the message; swapping the process-wide hook
    // here would race with other threads solving at the same time.)
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or(Err(LqrError::NotConverged {
        method,
        iterations: 0,
        residual: f64::NAN,
        tolerance: ACCEPT_RESIDUAL,
    }))
}

fn solve_care_inner(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<RiccatiSolution, LqrError> {
    let prob = Problem::new(a, b, q, r)?;
    let (alpha, gs, qs) = prob.balance_q_g();
    let h = hamiltonian(&prob.a, &gs, &qs);
    let (p0, sign_iters) = match hamiltonian_sign(h, "Hamiltonian eigenvalues on the imaginary axis") {
        Ok((s, iters, converged)) => match stable_subspace_graph(&s) {
            Some(p) => (p * alpha, iters),
            None => {
                return Err(prob.diagnose(
                    Time::Continuous,
                    format!(
                        "the stable invariant subspace of the Hamiltonian matrix is not of \
                         the form [I; P] (sign iteration {}converged after {iters} iterations)",
                        if converged { "" } else { "not " }
                    ),
                ))
            }
        },
        Err((reason, _)) => return Err(prob.diagnose(Time::Continuous, reason)),
    };
    let (best, steps) = match prob.care_eval(&p0) {
        Some(e0) => prob.newton(Time::Continuous, e0),
        None => {
            return Err(prob.diagnose(
                Time::Continuous,
                "the sign-function estimate of P is not finite".to_string(),
            ))
        }
    };
    prob.finish(
        Time::Continuous,
        best,
        sign_iters + steps,
        "CARE (matrix sign function + Newton-Kleinman)",
    )
}

/// Solves the discrete algebraic Riccati equation
/// `P = A'PA − A'PB (R + B'PB)⁻¹ B'PA + Q` for its stabilizing solution and returns `P`,
/// the gain `K = (R + B'PB)⁻¹ B'PA` (control law `u[k] = −K x[k]`, `A − BK` Schur stable),
/// the relative residual and the iteration count.
///
/// Method: structure-preserving doubling (SDA), falling back to the sign function of the
/// Cayley-transformed symplectic pencil, followed by Newton (Hewer) refinement (see the
/// module documentation for details and limits).
///
/// # Errors
///
/// As for [`solve_care`], with stability meaning `|λ| < 1`.
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<RiccatiSolution, LqrError> {
    guarded("DARE", || solve_dare_inner(a, b, q, r))
}

fn solve_dare_inner(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<RiccatiSolution, LqrError> {
    let prob = Problem::new(a, b, q, r)?;
    let (alpha, gs, qs) = prob.balance_q_g();
    let mut iterations = 0usize;
    let mut reasons: Vec<String> = Vec::new();
    let mut stable_but_inaccurate: Option<Eval> = None;

    // Attempt 1: SDA.
    match sda(&prob.a, &gs, &qs) {
        Ok((h, iters)) => {
            iterations += iters;
            match prob.dare_eval(&(h * alpha)) {
                Some(e0) => {
                    let (best, steps) = prob.newton(Time::Discrete, e0);
                    iterations += steps;
                    match prob.check(Time::Discrete, &best) {
                        Ok(()) => return Ok(prob.solution(best, iterations)),
                        Err(Check::Inaccurate) => stable_but_inaccurate = Some(best),
                        Err(Check::Unstable(reason)) => reasons.push(format!("SDA: {reason}")),
                    }
                }
                None => reasons.push("SDA: the estimate of P is not usable".to_string()),
            }
        }
        Err((reason, iters)) => {
            iterations += iters;
            reasons.push(format!("SDA: {reason}"));
        }
    }

    // Attempt 2: sign function of the Cayley-transformed symplectic pencil.
    match cayley_hamiltonian(&prob.a, &gs, &qs) {
        Some(hc) => match hamiltonian_sign(hc, "symplectic pencil eigenvalues on the unit circle") {
            Ok((s, iters, _)) => {
                iterations += iters;
                match stable_subspace_graph(&s).and_then(|p| prob.dare_eval(&(p * alpha))) {
                    Some(e0) => {
                        let (best, steps) = prob.newton(Time::Discrete, e0);
                        iterations += steps;
                        match prob.check(Time::Discrete, &best) {
                            Ok(()) => return Ok(prob.solution(best, iterations)),
                            Err(Check::Inaccurate) => {
                                let better = match &stable_but_inaccurate {
                                    Some(prev) => best.rel < prev.rel,
                                    None => true,
                                };
                                if better {
                                    stable_but_inaccurate = Some(best);
                                }
                            }
                            Err(Check::Unstable(reason)) => {
                                reasons.push(format!("Cayley sign function: {reason}"))
                            }
                        }
                    }
                    None => reasons.push(
                        "Cayley sign function: the stable deflating subspace is not of the \
                         form [I; P]"
                            .to_string(),
                    ),
                }
            }
            Err((reason, iters)) => {
                iterations += iters;
                reasons.push(format!("Cayley sign function: {reason}"));
            }
        },
        None => reasons.push(
            "the symplectic pencil has the eigenvalue -1 (on the unit circle) or is singular".to_string(),
        ),
    }

    if let Some(best) = stable_but_inaccurate {
        return Err(LqrError::NotConverged {
            method: "DARE (SDA / Cayley sign function + Newton-Hewer)",
            iterations,
            residual: best.rel,
            tolerance: ACCEPT_RESIDUAL,
        });
    }
    Err(prob.diagnose(Time::Discrete, reasons.join("; ")))
}

/// Continuous-time LQR gain `K = R⁻¹ B' P` (eq. 20) with `P` the stabilizing solution of the
/// CARE (eq. 21); the control law is `u = −K x`. See [`solve_care`].
///
/// # Errors
///
/// As for [`solve_care`].
pub fn lqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LqrError> {
    solve_care(a, b, q, r).map(|s| s.k)
}

/// Discrete-time LQR gain `K = (R + B'PB)⁻¹ B'PA` with `P` the stabilizing solution of the
/// DARE; the control law is `u[k] = −K x[k]`. See [`solve_dare`].
///
/// # Errors
///
/// As for [`solve_dare`].
pub fn dlqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LqrError> {
    solve_dare(a, b, q, r).map(|s| s.k)
}

/// Outcome of the final verification.
enum Check {
    /// Closed loop is stable but the residual is too large.
    Inaccurate,
    /// Closed loop is not (verifiably) stable.
    Unstable(String),
}

impl Problem {
    fn new(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Result<Self, LqrError> {
        let n = a.nrows();
        if n == 0 || a.ncols() != n {
            return Err(shape_error("A", "n x n with n >= 1".to_string(), a));
        }
        if b.nrows() != n || b.ncols() == 0 {
            return Err(shape_error("B", format!("{n} x m with m >= 1"), b));
        }
        let m = b.ncols();
        if q.nrows() != n || q.ncols() != n {
            return Err(shape_error("Q", format!("{n}x{n}"), q));
        }
        if r.nrows() != m || r.ncols() != m {
            return Err(shape_error("R", format!("{m}x{m}"), r));
        }
        for (name, mat) in [("A", a), ("B", b), ("Q", q), ("R", r)] {
            check_finite(name, mat)?;
        }

        // R: symmetric positive definite.
        let asym_r = relative_asymmetry(r);
        if asym_r > SYMMETRY_TOL {
            return Err(LqrError::RNotPositiveDefinite {
                detail: format!(
                    "not symmetric (relative asymmetry ||R - R'||_F / ||R||_F = {asym_r:e} > \
                     {SYMMETRY_TOL:e})"
                ),
            });
        }
        let r_sym = symmetrize(r);
        let r_eig = symmetric_extreme_eigenvalues(&r_sym);
        let r_chol = match (Cholesky::new(r_sym.clone()), r_eig) {
            (Some(c), Some((r_min, r_max))) if r_min > r_pd_threshold(r_max, m) => c,
            (Some(c), None) => c,
            (_, Some((r_min, r_max))) if r_min <= r_pd_threshold(r_max, m) => {
                let thr = r_pd_threshold(r_max, m);
                return Err(LqrError::RNotPositiveDefinite {
                    detail: format!(
                        "smallest eigenvalue {r_min:e} is not above the threshold {thr:e} \
                         (10 m eps times the largest eigenvalue {r_max:e})"
                    ),
                });
            }
            _ => {
                return Err(LqrError::RNotPositiveDefinite {
                    detail: "its Cholesky factorisation failed".to_string(),
                })
            }
        };
        let r_chol_l = r_chol.l();

        // Q: symmetric positive semidefinite.
        let asym_q = relative_asymmetry(q);
        if asym_q > SYMMETRY_TOL {
            return Err(LqrError::QNotPositiveSemidefinite {
                detail: format!(
                    "not symmetric (relative asymmetry ||Q - Q'||_F / ||Q||_F = {asym_q:e} > \
                     {SYMMETRY_TOL:e})"
                ),
            });
        }
        let q_sym = symmetrize(q);
        match symmetric_extreme_eigenvalues(&q_sym) {
            Some((q_min, q_max)) => {
                let tol = PSD_TOL * q_max.abs().max(q_min.abs());
                if q_min < -tol {
                    return Err(LqrError::QNotPositiveSemidefinite {
                        detail: format!(
                            "smallest eigenvalue {q_min:e} is below -{tol:e} (-{PSD_TOL:e} \
                             times ||Q||_2)"
                        ),
                    });
                }
            }
            None => {
                // Fallback test: Q + tol I must be positive definite.
                let tol = PSD_TOL * q_sym.norm();
                let shifted = &q_sym + DMatrix::identity(n, n) * tol.max(f64::MIN_POSITIVE);
                if Cholesky::new(shifted).is_none() {
                    return Err(LqrError::QNotPositiveSemidefinite {
                        detail: format!(
                            "Q + {tol:e} I is not positive definite (tolerance {PSD_TOL:e} \
                             times ||Q||_F)"
                        ),
                    });
                }
            }
        }

        // G = B R⁻¹ B' = Z'Z with Z = L⁻¹ B'.
        let z = r_chol_l.solve_lower_triangular(&b.transpose()).ok_or_else(|| {
            LqrError::RNotPositiveDefinite {
                detail: "its Cholesky factor is singular".to_string(),
            }
        })?;
        let g = z.transpose() * &z;
        check_finite("B R^-1 B'", &g)?;

        Ok(Problem {
            a: a.clone(),
            b: b.clone(),
            q: q_sym,
            r: r_sym,
            r_chol_l,
            g,
            n,
        })
    }

    /// Scaling `Q → Q/α`, `G → αG` so that both have equal norm (`P = α P_scaled`).
    fn balance_q_g(&self) -> (f64, DMatrix<f64>, DMatrix<f64>) {
        let nq = self.q.norm();
        let ng = self.g.norm();
        let mut alpha = 1.0;
        if nq > 0.0 && ng > 0.0 {
            let cand = (nq / ng).sqrt();
            if cand.is_finite() && cand > 0.0 {
                alpha = cand;
            }
        }
        (alpha, &self.g * alpha, &self.q / alpha)
    }

    /// CARE residual and gain at `p`.
    fn care_eval(&self, p: &DMatrix<f64>) -> Option<Eval> {
        if p.nrows() != self.n || p.ncols() != self.n || !all_finite(p) {
            return None;
        }
        let p = symmetrize(p);
        let btp = self.b.transpose() * &p;
        let y = self.r_chol_l.solve_lower_triangular(&btp)?;
        let k = self.r_chol_l.transpose().solve_upper_triangular(&y)?;
        let pgp = y.transpose() * &y;
        let atp = self.a.transpose() * &p;
        let f = &atp + atp.transpose() - &pgp + &self.q;
        let denom = 2.0 * atp.norm() + pgp.norm() + self.q.norm();
        let fnorm = f.norm();
        let rel = if denom > 0.0 { fnorm / denom } else { fnorm };
        if !rel.is_finite() || !all_finite(&k) {
            return None;
        }
        Some(Eval { p, k, f, rel })
    }

    /// DARE residual and gain at `p`.
    fn dare_eval(&self, p: &DMatrix<f64>) -> Option<Eval> {
        if p.nrows() != self.n || p.ncols() != self.n || !all_finite(p) {
            return None;
        }
        let p = symmetrize(p);
        let pa = &p * &self.a;
        let btpa = self.b.transpose() * &pa;
        let s = symmetrize(&(&self.r + self.b.transpose() * &p * &self.b));
        let l = Cholesky::new(s)?.l();
        let y = l.solve_lower_triangular(&btpa)?;
        let k = l.transpose().solve_upper_triangular(&y)?;
        let term = y.transpose() * &y;
        let atpa = symmetrize(&(self.a.transpose() * &pa));
        let f = &atpa - &p - &term + &self.q;
        let denom = atpa.norm() + p.norm() + term.norm() + self.q.norm();
        let fnorm = f.norm();
        let rel = if denom > 0.0 { fnorm / denom } else { fnorm };
        if !rel.is_finite() || !all_finite(&k) {
            return None;
        }
        Some(Eval { p, k, f, rel })
    }

    fn eval(&self, time: Time, p: &DMatrix<f64>) -> Option<Eval> {
        match time {
            Time::Continuous => self.care_eval(p),
            Time::Discrete => self.dare_eval(p),
        }
    }

    /// Newton refinement in defect-correction form; returns the best iterate and the number
    /// of steps taken.
    fn newton(&self, time: Time, start: Eval) -> (Eval, usize) {
        let mut cur = start;
        let mut best = cur.clone();
        let mut steps = 0;
        while steps < MAX_NEWTON && cur.rel > NEWTON_TARGET {
            let acl = &self.a - &self.b * &cur.k;
            let delta = match time {
                Time::Continuous => solve_lyapunov(&acl, &cur.f),
                Time::Discrete => solve_stein(&acl, &cur.f),
            };
            let Some(delta) = delta else { break };
            let Some(next) = self.eval(time, &(&cur.p + delta)) else {
                break;
            };
            steps += 1;
            let progress = next.rel < 0.5 * cur.rel;
            if next.rel < best.rel {
                best = next.clone();
            }
            if !progress && cur.rel < 1e-6 {
                break;
            }
            cur = next;
        }
        (best, steps)
    }

    /// Verifies closed-loop stability and the residual.
    fn check(&self, time: Time, e: &Eval) -> Result<(), Check> {
        let acl = &self.a - &self.b * &e.k;
        let scale = acl.norm();
        let Some(eigs) = eigenvalues(&acl) else {
            return Err(Check::Unstable(
                "the eigenvalues of the closed loop A - BK could not be computed".to_string(),
            ));
        };
        match time {
            Time::Continuous => {
                let max_re = eigs.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max);
                let hurwitz = max_re < -STABILITY_MARGIN * scale;
                if !hurwitz {
                    return Err(Check::Unstable(format!(
                        "the closed loop A - BK is not Hurwitz (largest real part of its \
                         eigenvalues {max_re:e})"
                    )));
                }
            }
            Time::Discrete => {
                let rho = eigs.iter().map(|z| z.norm()).fold(0.0, f64::max);
                let schur = rho < 1.0 - STABILITY_MARGIN * scale.max(1.0);
                if !schur {
                    return Err(Check::Unstable(format!(
                        "the closed loop A - BK is not Schur stable (spectral radius {rho})"
                    )));
                }
            }
        }
        if e.rel > ACCEPT_RESIDUAL {
            return Err(Check::Inaccurate);
        }
        Ok(())
    }

    fn finish(
        &self,
        time: Time,
        best: Eval,
        iterations: usize,
        method: &'static str,
    ) -> Result<RiccatiSolution, LqrError> {
        match self.check(time, &best) {
            Ok(()) => Ok(self.solution(best, iterations)),
            Err(Check::Inaccurate) => Err(LqrError::NotConverged {
                method,
                iterations,
                residual: best.rel,
                tolerance: ACCEPT_RESIDUAL,
            }),
            Err(Check::Unstable(reason)) => Err(self.diagnose(time, reason)),
        }
    }

    fn solution(&self, e: Eval, iterations: usize) -> RiccatiSolution {
        RiccatiSolution {
            p: e.p,
            k: e.k,
            residual: e.rel,
            iterations,
        }
    }

    /// Chooses between "not stabilizable" (PBH) and "no stabilizing solution".
    fn diagnose(&self, time: Time, reason: String) -> LqrError {
        match unstabilizable_mode(&self.a, &self.b, time) {
            Some((re, im, sigma)) => LqrError::NotStabilizable {
                time: time.name(),
                re,
                im,
                sigma,
            },
            None => LqrError::NoStabilizingSolution {
                equation: time.equation(),
                reason,
            },
        }
    }
}

fn shape_error(matrix: &'static str, expected: String, m: &DMatrix<f64>) -> LqrError {
    LqrError::Shape {
        matrix,
        expected,
        rows: m.nrows(),
        cols: m.ncols(),
    }
}

fn check_finite(matrix: &'static str, m: &DMatrix<f64>) -> Result<(), LqrError> {
    for col in 0..m.ncols() {
        for row in 0..m.nrows() {
            if !m[(row, col)].is_finite() {
                return Err(LqrError::NonFinite { matrix, row, col });
            }
        }
    }
    Ok(())
}

fn r_pd_threshold(r_max: f64, m: usize) -> f64 {
    10.0 * m as f64 * f64::EPSILON * r_max.abs()
}

fn all_finite(m: &DMatrix<f64>) -> bool {
    m.iter().all(|v| v.is_finite())
}

fn symmetrize(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

fn relative_asymmetry(m: &DMatrix<f64>) -> f64 {
    let norm = m.norm();
    if norm == 0.0 {
        0.0
    } else {
        (m - m.transpose()).norm() / norm
    }
}

/// Smallest and largest eigenvalue of a symmetric matrix.
fn symmetric_extreme_eigenvalues(m: &DMatrix<f64>) -> Option<(f64, f64)> {
    let n = m.nrows();
    let eig = SymmetricEigen::try_new(m.clone(), f64::EPSILON, 1000 + 100 * n)?;
    let vals = eig.eigenvalues;
    let min = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let max = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if min.is_finite() && max.is_finite() {
        Some((min, max))
    } else {
        None
    }
}

/// Hamiltonian matrix `[[A, −G], [−Q, −A']]`.
fn hamiltonian(a: &DMatrix<f64>, g: &DMatrix<f64>, q: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let mut h = DMatrix::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(a);
    h.view_mut((0, n), (n, n)).copy_from(&(-g));
    h.view_mut((n, 0), (n, n)).copy_from(&(-q));
    h.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));
    h
}

/// Cayley transform `(L + M)⁻¹ (L − M)` of the symplectic pencil
/// `L − λM = [[A, 0], [−Q, I]] − λ [[I, G], [0, A']]`; a Hamiltonian matrix whose stable
/// invariant subspace is the deflating subspace of the pencil for `|λ| < 1`.
fn cayley_hamiltonian(a: &DMatrix<f64>, g: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let mut e = DMatrix::zeros(2 * n, 2 * n);
    e.view_mut((0, 0), (n, n)).copy_from(&(a + &id));
    e.view_mut((0, n), (n, n)).copy_from(g);
    e.view_mut((n, 0), (n, n)).copy_from(&(-q));
    e.view_mut((n, n), (n, n)).copy_from(&(a.transpose() + &id));
    let mut f = DMatrix::zeros(2 * n, 2 * n);
    f.view_mut((0, 0), (n, n)).copy_from(&(a - &id));
    f.view_mut((0, n), (n, n)).copy_from(&(-g));
    f.view_mut((n, 0), (n, n)).copy_from(&(-q));
    f.view_mut((n, n), (n, n)).copy_from(&(&id - a.transpose()));
    let h = e.lu().solve(&f)?;
    if all_finite(&h) {
        Some(h)
    } else {
        None
    }
}

/// `J X` with `J = [[0, I], [−I, 0]]`.
fn j_times(x: &DMatrix<f64>, n: usize) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(2 * n, x.ncols());
    out.rows_mut(0, n).copy_from(&x.rows(n, n));
    out.rows_mut(n, n).copy_from(&(-x.rows(0, n)));
    out
}

/// Projects onto the Hamiltonian matrices: `Z ← −J sym(J Z)`.
fn make_hamiltonian(z: &DMatrix<f64>, n: usize) -> DMatrix<f64> {
    -j_times(&symmetrize(&j_times(z, n)), n)
}

/// Natural log of `|det|` from an LU factorisation; `None` if singular.
fn log_abs_det(lu: &nalgebra::LU<f64, Dyn, Dyn>) -> Option<f64> {
    let u = lu.u();
    let mut s = 0.0;
    for i in 0..u.nrows() {
        let d = u[(i, i)].abs();
        if d == 0.0 || !d.is_finite() {
            return None;
        }
        s += d.ln();
    }
    Some(s)
}

/// Scaled Newton iteration for the sign of a Hamiltonian matrix (`cause` names the
/// likely reason of a breakdown for the error message). Returns the sign matrix,
/// the iteration count and whether the iteration converged; on breakdown the reason and the
/// iteration count.
fn hamiltonian_sign(h: DMatrix<f64>, cause: &str) -> Result<(DMatrix<f64>, usize, bool), (String, usize)> {
    let dim = h.nrows();
    let n = dim / 2;
    let mut z = make_hamiltonian(&h, n);
    let mut scaling = true;
    let mut prev_change = f64::INFINITY;
    for it in 1..=MAX_SIGN_ITER {
        let lu = z.clone().lu();
        let singular = || {
            (
                format!(
                    "the matrix sign iteration broke down at step {it}: singular iterate \
                     ({cause})"
                ),
                it,
            )
        };
        let logdet = log_abs_det(&lu).ok_or_else(singular)?;
        let zinv = lu.try_inverse().ok_or_else(singular)?;
        let mut c = 1.0;
        if scaling {
            let cand = (logdet / dim as f64).exp();
            if cand.is_finite() && cand > 0.0 {
                c = cand;
            }
        }
        let znew = make_hamiltonian(&((&z / c + zinv * c) * 0.5), n);
        if !all_finite(&znew) {
            return Err(singular());
        }
        let norm = znew.norm();
        let change = (&znew - &z).norm() / norm.max(f64::MIN_POSITIVE);
        z = znew;
        if change < 1e-2 {
            scaling = false;
        }
        if change <= 1e-13 || (change < 1e-6 && !scaling && change >= prev_change) {
            return Ok((z, it, true));
        }
        prev_change = change;
    }
    Ok((z, MAX_SIGN_ITER, false))
}

/// Solves `(S + I) [I; P] = 0` for `P` in the least-squares sense (QR), where `S` is the
/// sign of a `2n × 2n` matrix whose stable invariant subspace is `span [I; P]`.
fn stable_subspace_graph(s: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = s.nrows() / 2;
    let mut m = s.clone();
    for i in 0..2 * n {
        m[(i, i)] += 1.0;
    }
    let lhs = m.columns(n, n).into_owned();
    let rhs = -m.columns(0, n).into_owned();
    let qr = lhs.qr();
    let qtb = qr.q().transpose() * rhs;
    let p = qr.r().solve_upper_triangular(&qtb)?;
    if all_finite(&p) {
        Some(symmetrize(&p))
    } else {
        None
    }
}

/// Structure-preserving doubling algorithm for `X = A'X(I + GX)⁻¹A + H`.
fn sda(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, usize), (String, usize)> {
    let n = a.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let mut ak = a.clone();
    let mut gk = g.clone();
    let mut hk = q.clone();
    for it in 1..=MAX_SDA_ITER {
        let w = &id + &gk * &hk;
        let lu = w.lu();
        let (Some(wa), Some(wg)) = (lu.solve(&ak), lu.solve(&gk)) else {
            return Err((format!("I + G_k H_k became singular at step {it}"), it));
        };
        let a_next = &ak * &wa;
        let g_next = symmetrize(&(&gk + &ak * wg * ak.transpose()));
        let h_next = symmetrize(&(&hk + ak.transpose() * &hk * &wa));
        if !(all_finite(&a_next) && all_finite(&g_next) && all_finite(&h_next)) {
            return Err((format!("the doubling iteration diverged at step {it}"), it));
        }
        let change = (&h_next - &hk).norm();
        let norm = h_next.norm();
        ak = a_next;
        gk = g_next;
        hk = h_next;
        if change <= 1e-14 * norm {
            return Ok((hk, it));
        }
    }
    Ok((hk, MAX_SDA_ITER))
}

/// Solves the Lyapunov equation `A'X + XA + C = 0` (symmetric `C`).
fn solve_lyapunov(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    if a.nrows() <= KRON_MAX_N {
        lyapunov_kron(a, c)
    } else {
        lyapunov_sign(a, c)
    }
}

/// Solves the Stein equation `A'XA − X + C = 0` (symmetric `C`).
fn solve_stein(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    if a.nrows() <= KRON_MAX_N {
        stein_kron(a, c)
    } else {
        stein_smith(a, c)
    }
}

/// Solves the `n² × n²` linear system `K vec(X) = −vec(C)` and returns the symmetrised `X`.
fn kron_solve(k: DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = c.nrows();
    let rhs = DVector::from_iterator(n * n, c.iter().map(|v| -v));
    let x = k.lu().solve(&rhs)?;
    let x = DMatrix::from_column_slice(n, n, x.as_slice());
    if all_finite(&x) {
        Some(symmetrize(&x))
    } else {
        None
    }
}

/// Lyapunov equation in Kronecker form: `(I ⊗ A' + A' ⊗ I) vec(X) = −vec(C)`.
fn lyapunov_kron(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let mut k = DMatrix::zeros(n * n, n * n);
    for j in 0..n {
        for i in 0..n {
            let row = i + j * n;
            for l in 0..n {
                // (A'X)_{ij} = Σ_l A_{li} X_{lj};  (XA)_{ij} = Σ_l X_{il} A_{lj}.
                k[(row, l + j * n)] += a[(l, i)];
                k[(row, i + l * n)] += a[(l, j)];
            }
        }
    }
    kron_solve(k, c)
}

/// Stein equation in Kronecker form: `(A' ⊗ A' − I) vec(X) = −vec(C)`.
fn stein_kron(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let mut k = DMatrix::zeros(n * n, n * n);
    for j in 0..n {
        for i in 0..n {
            let row = i + j * n;
            // (A'XA)_{ij} = Σ_{k,l} A_{ki} X_{kl} A_{lj}.
            for l in 0..n {
                let alj = a[(l, j)];
                for kk in 0..n {
                    k[(row, kk + l * n)] += a[(kk, i)] * alj;
                }
            }
            k[(row, row)] -= 1.0;
        }
    }
    kron_solve(k, c)
}

/// Lyapunov equation by the scaled sign-function iteration (Roberts); needs `A` Hurwitz.
fn lyapunov_sign(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let mut ak = a.clone();
    let mut ck = symmetrize(c);
    let mut scaling = true;
    let mut prev_change = f64::INFINITY;
    for _ in 0..MAX_SIGN_ITER {
        let lu = ak.clone().lu();
        let logdet = log_abs_det(&lu)?;
        let inv = lu.try_inverse()?;
        let mut s = 1.0;
        if scaling {
            let cand = (logdet / n as f64).exp();
            if cand.is_finite() && cand > 0.0 {
                s = cand;
            }
        }
        let c_next = symmetrize(&((&ck / s + inv.transpose() * &ck * &inv * s) * 0.5));
        let a_next = (&ak / s + inv * s) * 0.5;
        if !(all_finite(&a_next) && all_finite(&c_next)) {
            return None;
        }
        let change = (&a_next - &ak).norm() / a_next.norm().max(f64::MIN_POSITIVE);
        ak = a_next;
        ck = c_next;
        if change < 1e-2 {
            scaling = false;
        }
        if change <= 1e-14 || (change < 1e-6 && !scaling && change >= prev_change) {
            break;
        }
        prev_change = change;
    }
    // Converged to −I only if A was Hurwitz.
    let id = DMatrix::<f64>::identity(n, n);
    if (&ak + id).norm() > 1e-6 * (n as f64).sqrt() {
        return None;
    }
    Some(ck * 0.5)
}

/// Stein equation by the squared Smith iteration; needs `A` Schur stable.
fn stein_smith(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let mut ak = a.clone();
    let mut x = symmetrize(c);
    for _ in 0..64 {
        let inc = symmetrize(&(ak.transpose() * &x * &ak));
        x += &inc;
        ak = &ak * &ak;
        if !(all_finite(&x) && all_finite(&ak)) {
            return None;
        }
        if inc.norm() <= f64::EPSILON * x.norm() && ak.norm() < 1.0 {
            return Some(x);
        }
    }
    None
}

/// Diagonal similarity balancing (Parlett–Reinsch, powers of 2, exact in floating point);
/// improves the accuracy of the computed eigenvalues of badly scaled matrices.
fn balance(m: &DMatrix<f64>) -> DMatrix<f64> {
    let n = m.nrows();
    let mut b = m.clone();
    for _sweep in 0..100 {
        let mut converged = true;
        for i in 0..n {
            let mut c = 0.0;
            let mut r = 0.0;
            for j in 0..n {
                if j != i {
                    c += b[(j, i)].abs();
                    r += b[(i, j)].abs();
                }
            }
            if c == 0.0 || r == 0.0 || !c.is_finite() || !r.is_finite() {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            let mut guard = 0;
            while c < r / 2.0 && guard < 64 {
                f *= 2.0;
                c *= 4.0;
                guard += 1;
            }
            while c >= r * 2.0 && guard < 128 {
                f /= 2.0;
                c /= 4.0;
                guard += 1;
            }
            // Scaled sums: column i multiplied by f, row i divided by f.
            let new_sum = c / f + r / f;
            if new_sum < 0.95 * s && f != 1.0 {
                converged = false;
                for j in 0..n {
                    b[(i, j)] /= f;
                }
                for j in 0..n {
                    b[(j, i)] *= f;
                }
            }
        }
        if converged {
            break;
        }
    }
    b
}

/// Eigenvalues of a real square matrix (balanced real Schur form); `None` if the QR
/// algorithm does not converge.
fn eigenvalues(m: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    if !all_finite(m) {
        return None;
    }
    let n = m.nrows();
    let mut bal = balance(m);
    if !all_finite(&bal) {
        bal = m.clone();
    }
    let max_iter = 1000 + 100 * n;
    if let Some(s) = Schur::try_new(bal.clone(), f64::EPSILON, max_iter) {
        let e: Vec<Complex<f64>> = s.complex_eigenvalues().iter().copied().collect();
        if e.iter().all(|z| z.re.is_finite() && z.im.is_finite()) {
            return Some(e);
        }
    }
    // Retry with a shift, which changes the QR shifts (the QR algorithm used here has no
    // exceptional shifts).
    let shift = 0.5 * bal.norm() / (n as f64).sqrt();
    let mut shifted = bal;
    for i in 0..n {
        shifted[(i, i)] += shift;
    }
    let s = Schur::try_new(shifted, f64::EPSILON, max_iter)?;
    let e: Vec<Complex<f64>> = s
        .complex_eigenvalues()
        .iter()
        .map(|z| Complex::new(z.re - shift, z.im))
        .collect();
    if e.iter().all(|z| z.re.is_finite() && z.im.is_finite()) {
        Some(e)
    } else {
        None
    }
}

/// PBH test: an eigenvalue `λ` of `A` that is not strictly stable with
/// `σ_min([A − λI, B]) ≤ PBH_TOL ‖[A, B]‖_F`. Returns `(Re λ, Im λ, relative σ_min)`.
fn unstabilizable_mode(a: &DMatrix<f64>, b: &DMatrix<f64>, time: Time) -> Option<(f64, f64, f64)> {
    let n = a.nrows();
    let m = b.ncols();
    // The PBH rank test is scale invariant: run it on (A, B)/s, s the largest
    // |entry|, so that finite but extreme data (entries near f64::MAX) cannot
    // overflow inside the eigenvalue and singular value iterations (nalgebra's
    // SVD panics on the NaN such an overflow makes). Eigenvalues scale by s.
    // The eigenvalues come from A / max|A| (so that a B much larger than A
    // cannot push A's entries into underflow), the PBH matrices from the pair
    // scaled by one common s.
    let unit = |v: f64| if v > 0.0 && v.is_finite() { v } else { 1.0 };
    let sa = unit(a.amax());
    let s = unit(a.amax().max(b.amax()));
    let eigs: Vec<Complex<f64>> = eigenvalues(&(a / sa))?.into_iter().map(|z| z * sa).collect();
    let (a, b) = (a / s, b / s);
    let a_norm = a.norm();
    let scale = (a_norm * a_norm + b.norm_squared()).sqrt();
    let mut worst: Option<(f64, f64, f64)> = None;
    for lam in eigs {
        if !(lam.re.is_finite() && lam.im.is_finite()) {
            continue; // |λ| beyond f64::MAX: no PBH matrix to test
        }
        let not_stable = match time {
            Time::Continuous => lam.re >= -1e-8 * a_norm * s,
            Time::Discrete => lam.norm() >= 1.0 - 1e-8,
        };
        let lam = lam / s;
        if !not_stable {
            continue;
        }
        let mut pbh = DMatrix::<Complex<f64>>::zeros(n, n + m);
        for j in 0..n {
            for i in 0..n {
                pbh[(i, j)] = Complex::new(a[(i, j)], 0.0);
            }
            pbh[(j, j)] -= lam;
        }
        for j in 0..m {
            for i in 0..n {
                pbh[(i, n + j)] = Complex::new(b[(i, j)], 0.0);
            }
        }
        let Some(svd) = SVD::try_new(pbh, false, false, f64::EPSILON, 1000 + 100 * n) else {
            continue;
        };
        let sigma_min = svd.singular_values.iter().copied().fold(f64::INFINITY, f64::min);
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
    fn larger_systems_use_iterative_lyapunov_and_stein() {
        let mut rng = Rng::new(5);
        for n in [KRON_MAX_N + 1, 24] {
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
    fn lyapunov_and_stein_solvers_agree() {
        let mut rng = Rng::new(11);
        for n in 1..=6 {
            let c = random_psd(&mut rng, n, n);
            let a = rng.matrix(n, n) - DMatrix::identity(n, n) * 4.0;
            let x1 = lyapunov_kron(&a, &c).expect("kron");
            let x2 = lyapunov_sign(&a, &c).expect("sign");
            let res = a.transpose() * &x1 + &x1 * &a + &c;
            assert!(res.norm() < 1e-12 * c.norm(), "{res}");
            assert!((&x1 - &x2).norm() < 1e-10 * x1.norm());
            let a = rng.matrix(n, n) * (0.3 / (n as f64).sqrt());
            let y1 = stein_kron(&a, &c).expect("kron");
            let y2 = stein_smith(&a, &c).expect("smith");
            let res = a.transpose() * &y1 * &a - &y1 + &c;
            assert!(res.norm() < 1e-12 * c.norm(), "{res}");
            assert!((&y1 - &y2).norm() < 1e-10 * y1.norm());
        }
        // Not Hurwitz / not Schur: the iterative solvers refuse.
        let a = DMatrix::identity(2, 2);
        let c = DMatrix::identity(2, 2);
        assert!(lyapunov_sign(&a, &c).is_none());
        assert!(stein_smith(&(a * 2.0), &c).is_none());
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
            match &err {
                LqrError::NotStabilizable { re, im, .. } => {
                    assert!((re - 2.0).abs() < 1e-12 && *im == 0.0, "{err}")
                }
                other => panic!("{time:?}: unexpected {other:?}"),
            }
            assert!(err.to_string().contains("not stabilizable"), "{err}");
        }
        // Uncontrollable mode exactly on the boundary.
        let a = mat(&[&[0.0, 0.0], &[0.0, -1.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let err = solve_care(&a, &b, &q, &r).expect_err("marginal uncontrollable");
        assert!(matches!(err, LqrError::NotStabilizable { .. }), "{err:?}");
        let a = mat(&[&[1.0, 0.0], &[0.0, 0.5]]);
        let err = solve_dare(&a, &b, &q, &r).expect_err("marginal uncontrollable");
        assert!(matches!(err, LqrError::NotStabilizable { .. }), "{err:?}");
        // B = 0 with an unstable A.
        let a = mat(&[&[0.5]]);
        let b0 = mat(&[&[0.0]]);
        let q1 = mat(&[&[1.0]]);
        let err = solve_care(&a, &b0, &q1, &r).expect_err("B = 0");
        assert!(matches!(err, LqrError::NotStabilizable { .. }), "{err:?}");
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
            matches!(err, LqrError::NoStabilizingSolution { equation: "CARE", .. }),
            "{err:?}"
        );
        // Rotation, Q = 0: symplectic eigenvalues on the unit circle.
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let a = mat(&[&[c, -s], &[s, c]]);
        let err = solve_dare(&a, &b, &q, &r).expect_err("no stabilizing DARE solution");
        assert!(
            matches!(err, LqrError::NoStabilizingSolution { equation: "DARE", .. }),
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
            assert!(matches!(err, LqrError::RNotPositiveDefinite { .. }), "{err:?}");
            let err = solve_dare(&a, &b, &q, &r).expect_err("R not PD");
            assert!(matches!(err, LqrError::RNotPositiveDefinite { .. }), "{err:?}");
        }
        let b2 = DMatrix::identity(2, 2);
        let r_indef = mat(&[&[1.0, 2.0], &[2.0, 1.0]]);
        let err = solve_care(&a, &b2, &q, &r_indef).expect_err("R indefinite");
        assert!(err
            .to_string()
            .starts_with("R is not symmetric positive definite"));
        let r_asym = mat(&[&[1.0, 0.5], &[0.0, 1.0]]);
        let err = solve_care(&a, &b2, &q, &r_asym).expect_err("R asymmetric");
        assert!(err.to_string().contains("not symmetric"), "{err}");

        let r = mat(&[&[1.0]]);
        let q_indef = mat(&[&[1.0, 0.0], &[0.0, -1e-3]]);
        let err = solve_care(&a, &b, &q_indef, &r).expect_err("Q indefinite");
        assert!(
            matches!(err, LqrError::QNotPositiveSemidefinite { .. }),
            "{err:?}"
        );
        let err = solve_dare(&a, &b, &q_indef, &r).expect_err("Q indefinite");
        assert!(
            matches!(err, LqrError::QNotPositiveSemidefinite { .. }),
            "{err:?}"
        );
        let q_asym = mat(&[&[1.0, 1.0], &[0.0, 1.0]]);
        let err = solve_care(&a, &b, &q_asym, &r).expect_err("Q asymmetric");
        assert!(
            matches!(err, LqrError::QNotPositiveSemidefinite { .. }),
            "{err:?}"
        );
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
        assert_eq!(
            solve_care(&a_nan, &b, &q, &r).unwrap_err(),
            LqrError::NonFinite {
                matrix: "A",
                row: 1,
                col: 0
            }
        );
        let mut b_inf = b.clone();
        b_inf[(0, 0)] = f64::INFINITY;
        assert!(matches!(
            solve_dare(&a, &b_inf, &q, &r),
            Err(LqrError::NonFinite { matrix: "B", .. })
        ));
        let mut q_nan = q.clone();
        q_nan[(0, 1)] = f64::NAN;
        assert!(matches!(
            solve_care(&a, &b, &q_nan, &r),
            Err(LqrError::NonFinite { matrix: "Q", .. })
        ));
        let r_nan = mat(&[&[f64::NAN]]);
        let err = solve_dare(&a, &b, &q, &r_nan).unwrap_err();
        assert!(matches!(err, LqrError::NonFinite { matrix: "R", .. }));
        assert!(err.to_string().contains("matrix R"), "{err}");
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
        let shape = |res: Result<RiccatiSolution, LqrError>, name: &str| match res {
            Err(LqrError::Shape { matrix, .. }) => assert_eq!(matrix, name),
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
        assert_eq!(err.to_string(), "matrix R has shape 2x2, expected 1x1");
        let err = solve_care(&e, &b, &q, &r).unwrap_err();
        assert_eq!(
            err.to_string(),
            "matrix A has shape 0x0, expected n x n with n >= 1"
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
