//! The inter-execution lower bound `tau_min*` (eq. 29, corrected) and the
//! degeneracy it implies for the exp reference.
//!
//! `M(tau) = Phi(tau)^T P2 Phi(tau) - W(tau)` per channel (the 12x12 matrix
//! is `I6 (x) M`), `W = exp(-lambda tau) P2` or `e^(Acl^T tau) P2 e^(Acl tau)`.
//! While `M(tau)` is negative definite no `xi != 0` can trigger, so
//! `tau_min*` is the first `tau > 0` where `lambda_max(M(tau))` rises through
//! 0. Eq. (29) asks for `det M(tau) = 0` instead, but the 12x12 determinant
//! is `(det M)^6 >= 0` and never changes sign, and `det M = 0` at the
//! crossing only by coincidence of both eigenvalues: scanning it is wrong.
//!
//! Behaviour at `tau -> 0` (why `tau_min* = 0` for `lambda >= lambda_o` and
//! for cl), with `Phi(0) = I`, `Phi' (0) = Acl`, `Phi''(0) = A2 Acl`:
//! - exp: `M'(0) = Acl^T P2 + P2 Acl + lambda P2 = lambda P2 - I`, which has
//!   the eigenvalue `lambda / lambda_o - 1`: positive for `lambda > lambda_o`
//!   (the bound is 0), negative definite for `lambda < lambda_o` (a positive
//!   bound exists). This is decided analytically, because for `lambda` just
//!   above `lambda_o` the positive stretch `(0, ~(lambda/lambda_o - 1)/c)` is
//!   shorter than any scan step. At `lambda = lambda_o` exactly the first
//!   order vanishes along the top eigenvector `u` of `P2` and
//!   `u^T M''(0) u` decides, with `M''(0) = (A2 Acl)^T P2 + P2 A2 Acl
//!   + 2 Acl^T P2 Acl - lambda^2 P2`. For the default gain it is -5.79 < 0,
//!   so at `lambda = lambda_o` the bound is positive (0.3021 s), the limit
//!   from below: `tau_min*` jumps to 0 only for `lambda > lambda_o`.
//! - cl: `W'(0) = Acl^T P2 + P2 Acl` equals the first-order term of
//!   `Phi^T P2 Phi`, so `M'(0) = 0` exactly.
//!   Second order: `M''(0) = -(N^T P2 + P2 N)` with `N = B2 k Acl` (the held
//!   input lags the continuous one by `tau^2/2 B2 k Acl xi`). `N^T P2 + P2 N
//!   = g w^T + w g^T` with `g = (k Acl)^T`, `w = P2 B2` has eigenvalues
//!   `g.w +- |g||w|`, one of each sign unless `g || w`, so `M''(0)` is
//!   indefinite and `lambda_max(M(tau)) ~ tau^2 > 0` right away: no positive
//!   bound, the tick `dT` is the floor.

use crate::design::{sym2_lambda_max, LinearDesign};
use crate::reference::Reference;
use nalgebra::Matrix2;
use std::fmt;

/// Smallest `tau` examined: a crossing below it is reported as 0.
pub const TAU_RESOLUTION: f64 = 1e-5;
/// Longest `tau` examined: no crossing before it gives `None`.
pub const TAU_HORIZON: f64 = 20.0;
/// Largest scan step (s); the step is `min(5 % of tau, this)`.
const TAU_MAX_STEP: f64 = 1e-3;
/// Width the bracketing interval is bisected down to (s).
const TAU_TOL: f64 = 1e-12;

/// `M(tau)` for one channel.
pub fn zeno_matrix(design: &LinearDesign, reference: Reference, tau: f64) -> Matrix2<f64> {
    let p2 = design.p2();
    let phi = design.phi_at(tau);
    let w = match reference {
        Reference::Exp { lambda } => p2 * (-lambda * tau).exp(),
        Reference::ClosedLoop => {
            let e = (design.acl() * tau).exp();
            e.transpose() * p2 * e
        }
    };
    phi.transpose() * p2 * phi - w
}

fn lambda_max_m(design: &LinearDesign, reference: Reference, tau: f64) -> f64 {
    sym2_lambda_max(&zeno_matrix(design, reference, tau))
}

/// `tau_min*`: `Some(0.0)` if `lambda_max(M)` is positive right away (exp:
/// `lambda > lambda_o`, decided from `M'(0)`; otherwise: positive at
/// [`TAU_RESOLUTION`]), `None` if it stays `<= 0` up to [`TAU_HORIZON`],
/// otherwise the first upward crossing, refined by bisection to ~1e-12 s.
pub fn tau_min_star(design: &LinearDesign, reference: Reference) -> Option<f64> {
    if let Reference::Exp { lambda } = reference {
        // First order: M'(0) = lambda P2 - I has a positive eigenvalue.
        if lambda * sym2_lambda_max(&design.p2()) > 1.0 {
            return Some(0.0);
        }
    }
    let mut lo = TAU_RESOLUTION;
    if lambda_max_m(design, reference, lo) > 0.0 {
        return Some(0.0);
    }
    while lo < TAU_HORIZON {
        let hi = (lo + (0.05 * lo).min(TAU_MAX_STEP)).min(TAU_HORIZON);
        if lambda_max_m(design, reference, hi) > 0.0 {
            let (mut a, mut b) = (lo, hi);
            while b - a > TAU_TOL {
                let mid = 0.5 * (a + b);
                if lambda_max_m(design, reference, mid) > 0.0 {
                    b = mid;
                } else {
                    a = mid;
                }
            }
            return Some(0.5 * (a + b));
        }
        lo = hi;
    }
    None
}

/// Whether a design/reference/horizon makes self-triggering trivial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Degeneracy {
    /// The reference assessed.
    pub reference: Reference,
    /// Longest hold in ticks.
    pub m_max: usize,
    /// Tick (s).
    pub dt: f64,
    /// `1 / lambda_max(P2)`.
    pub lambda_o: f64,
    /// See [`tau_min_star`].
    pub tau_min_star: Option<f64>,
    /// `tau_min* > m_max dT` (or no crossing at all): then `M(i dT)` is
    /// negative semidefinite for every `i <= m_max`, every `sigma_i <= 0`,
    /// and every decision is `m = M_max` (periodic at `M_max dT`). For the
    /// default gain this happens exactly for exp with `lambda <= lambda_o`
    /// and `M_max <= 151` (`tau_min* >= 0.3021 s` there); cl and
    /// `lambda > lambda_o` have `tau_min* = 0`.
    pub degenerate: bool,
}

/// Assesses [`Degeneracy`].
pub fn degeneracy(design: &LinearDesign, reference: Reference, m_max: usize) -> Degeneracy {
    let tau = tau_min_star(design, reference);
    let horizon = m_max as f64 * design.dt();
    // Not keyed on the reference: whatever makes M(tau) negative on
    // (0, m_max dT] makes the test vacuous. None: no crossing before
    // TAU_HORIZON, i.e. beyond any horizon.
    let degenerate = tau.is_none_or(|t| t > horizon);
    Degeneracy {
        reference,
        m_max,
        dt: design.dt(),
        lambda_o: design.lambda_o(),
        tau_min_star: tau,
        degenerate,
    }
}

impl Degeneracy {
    /// See the `degenerate` field.
    pub fn is_degenerate(&self) -> bool {
        self.degenerate
    }

    /// A one-paragraph explanation for users (a warning when degenerate).
    pub fn explanation(&self) -> String {
        let horizon_ms = self.m_max as f64 * self.dt * 1e3;
        let tau = match self.tau_min_star {
            Some(t) => format!("tau_min* = {:.4} s ({} ticks)", t, (t / self.dt).floor() as u64),
            None => format!("tau_min* > {TAU_HORIZON} s (no crossing found)"),
        };
        if self.degenerate {
            format!(
                "degenerate trigger: reference {} (lambda_o = {:.6}): {tau} \
                 exceeds M_max dT = {horizon_ms:.1} ms, so every sigma_i < 0 and every hold is \
                 M_max = {} ticks: the loop is just periodic at {horizon_ms:.1} ms. Real \
                 triggering needs the cl reference or lambda > lambda_o.",
                self.reference, self.lambda_o, self.m_max
            )
        } else {
            format!(
                "reference {} (lambda_o = {:.6}), M_max = {} ({horizon_ms:.1} ms): {tau}; \
                 holds vary with the error (expect mostly 1 or M_max).",
                self.reference, self.lambda_o, self.m_max
            )
        }
    }
}

impl fmt::Display for Degeneracy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.explanation())
    }
}
