//! The reduced self-triggered test: off-line `Q_i`, on-line three sums.
//!
//! `sigma_i(xi_k) = V_a(t_k + i dT) - V_b(i) = sum_c xi_c^T Q_i xi_c` with
//! `Q_i = Phi_i^T P2 Phi_i - W_i`. Writing `Q_i = [[q11,q12],[q12,q22]]`,
//! `sigma_i = q11 S_ee + 2 q12 S_ed + q22 S_dd` where the sums run over the six
//! channels, so each `i` costs three multiply-adds and `decide` allocates
//! nothing.

use crate::design::{DesignError, LinearDesign};
use crate::reference::{Reference, Rule};
use crate::MAX_HORIZON;
use nalgebra::Matrix2;

/// The three channel sums a quadratic form `I6 (x) Q` needs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorSums {
    /// `sum_c e_c^2`.
    pub s_ee: f64,
    /// `sum_c e_c e_dot_c`.
    pub s_ed: f64,
    /// `sum_c e_dot_c^2`.
    pub s_dd: f64,
}

impl ErrorSums {
    /// Sums of the full error vector `[e1, e1_dot, ..., e6, e6_dot]`.
    pub fn from_xi(xi: &[f64; 12]) -> Self {
        let mut s = ErrorSums::default();
        for c in xi.chunks_exact(2) {
            s.s_ee += c[0] * c[0];
            s.s_ed += c[0] * c[1];
            s.s_dd += c[1] * c[1];
        }
        s
    }

    /// `sum_c xi_c^T Q xi_c` for coefficients `[q11, 2 q12, q22]`.
    #[inline]
    pub fn quad(&self, c: &[f64; 3]) -> f64 {
        c[0] * self.s_ee + c[1] * self.s_ed + c[2] * self.s_dd
    }
}

/// A trigger decision taken at `t_k`.
///
/// `margin = -(max_{1<=j<=m} sigma_j) / V`: the predicted slack of `V_a`
/// below `V_b` over the chosen hold, as a fraction of `V(xi_k)`.
/// It is `>= 0` exactly when every predicted `sigma_j` over the hold is
/// `<= 0` (always so under [`Rule::First`] unless the forced minimum hold of 1
/// already violates; [`Rule::Literal`] may hold through a violation and then
/// reports a negative margin).
/// At `xi_k = 0` (`V == 0`) every `sigma` is 0: `m = M_max`, `margin = 0`.
/// A non-finite `xi` fails every test: `m = 1`, `margin` NaN.
/// Periodic policies report `margin = NaN` (no test is made).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// Hold length in ticks, `>= 1`.
    pub m: u32,
    /// `V(xi_k) = sum_c xi_c^T P2 xi_c`.
    pub v: f64,
    /// See the type-level doc.
    pub margin: f64,
}

/// Applies `rule` to `sigma(1..=m_max)`; shared by the reduced and the
/// literal form so that both decide identically on identical sigmas.
pub(crate) fn apply_rule(m_max: usize, rule: Rule, v: f64, mut sigma: impl FnMut(usize) -> f64) -> Decision {
    let mut running_max = f64::NEG_INFINITY;
    let mut m = 0usize;
    let mut worst = f64::NEG_INFINITY;
    let mut sigma_1 = f64::NAN;
    for i in 1..=m_max {
        let s = sigma(i);
        if i == 1 {
            sigma_1 = s;
        }
        // False for NaN, so a NaN sigma counts as a violation.
        let ok = s <= 0.0;
        running_max = running_max.max(s);
        if ok {
            m = i;
            worst = running_max;
        } else if rule == Rule::First {
            break;
        }
    }
    if m == 0 {
        // Nothing passed: the minimum hold, reporting its own violation.
        m = 1;
        worst = sigma_1;
    }
    let margin = if v == 0.0 { 0.0 } else { -worst / v };
    Decision { m: m as u32, v, margin }
}

pub(crate) fn validate(reference: Reference, m_max: usize) -> Result<(), DesignError> {
    if !(1..=MAX_HORIZON).contains(&m_max) {
        return Err(DesignError::HorizonOutOfRange {
            m_max,
            max: MAX_HORIZON,
        });
    }
    if let Reference::Exp { lambda } = reference {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(DesignError::InvalidLambda { lambda });
        }
    }
    Ok(())
}

/// `[q11, 2 q12, q22]` of a (nearly) symmetric 2x2 matrix.
fn coeffs(q: &Matrix2<f64>) -> [f64; 3] {
    [q[(0, 0)], q[(0, 1)] + q[(1, 0)], q[(1, 1)]]
}

/// Precomputed `Q_1..Q_M_max` for one design and reference.
#[derive(Debug, Clone, PartialEq)]
pub struct TriggerTable {
    /// `[q11, 2 q12, q22]` of `Q_1..Q_MAX_HORIZON`, one array per
    /// coefficient (structure of arrays) so that `decide` computes several
    /// `sigma_i` per instruction.
    q: Coeffs,
    p2: [f64; 3],
    m_max: usize,
    reference: Reference,
    dt: f64,
}

impl TriggerTable {
    /// Precomputes `Q_i = Phi_i^T P2 Phi_i - W_i`, `i = 1..=m_max`, with
    /// `Phi_i = S M_a^i S^T` and `W_i = exp(-lambda i dT) P2` (exp) or
    /// `e^(Acl^T s) P2 e^(Acl s)`, `s = i dT` (cl).
    pub fn new(design: &LinearDesign, reference: Reference, m_max: usize) -> Result<Self, DesignError> {
        validate(reference, m_max)?;
        let p2 = design.p2();
        let m_a = design.m_a();
        let e_cl = (design.acl() * design.dt()).exp();
        let mut q = [[0.0; 3]; MAX_HORIZON];
        let mut m_pow = m_a;
        let mut e_pow = e_cl;
        for (idx, qi) in q.iter_mut().enumerate().take(m_max) {
            let i = idx + 1;
            let phi = m_pow.fixed_view::<2, 2>(0, 0).into_owned();
            let w = match reference {
                Reference::Exp { lambda } => p2 * (-lambda * i as f64 * design.dt()).exp(),
                Reference::ClosedLoop => e_pow.transpose() * p2 * e_pow,
            };
            *qi = coeffs(&(phi.transpose() * p2 * phi - w));
            m_pow *= m_a;
            e_pow *= e_cl;
        }
        let mut cols = Coeffs {
            ee: [0.0; MAX_HORIZON],
            ed: [0.0; MAX_HORIZON],
            dd: [0.0; MAX_HORIZON],
        };
        for (k, c) in q.iter().enumerate() {
            cols.ee[k] = c[0];
            cols.ed[k] = c[1];
            cols.dd[k] = c[2];
        }
        Ok(Self {
            q: cols,
            p2: coeffs(&p2),
            m_max,
            reference,
            dt: design.dt(),
        })
    }

    /// Longest hold in ticks.
    pub fn m_max(&self) -> usize {
        self.m_max
    }

    /// The reference the table was built for.
    pub fn reference(&self) -> Reference {
        self.reference
    }

    /// Tick in seconds.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// `Q_i` as a 2x2 matrix, `1 <= i <= m_max`.
    pub fn q(&self, i: usize) -> Matrix2<f64> {
        assert!((1..=self.m_max).contains(&i), "i = {i} outside 1..=m_max");
        let c = self.q.at(i - 1);
        Matrix2::new(c[0], 0.5 * c[1], 0.5 * c[1], c[2])
    }

    /// `V(xi_k) = sum_c xi_c^T P2 xi_c` from the sums.
    #[inline]
    pub fn v(&self, sums: &ErrorSums) -> f64 {
        sums.quad(&self.p2)
    }

    /// `sigma_i`; `sigma_0 = 0` by definition. Panics if `i > m_max`.
    #[inline]
    pub fn sigma(&self, sums: &ErrorSums, i: usize) -> f64 {
        if i == 0 {
            return 0.0;
        }
        assert!(i <= self.m_max, "i = {i} > m_max = {}", self.m_max);
        sums.quad(&self.q.at(i - 1))
    }

    /// The hold for error `xi` (`[e1, e1_dot, ..., e6, e6_dot]`) under `rule`.
    /// No allocation.
    pub fn decide(&self, xi: &[f64; 12], rule: Rule) -> Decision {
        let sums = ErrorSums::from_xi(xi);
        let v = self.v(&sums);
        match rule {
            Rule::First => self.decide_first(&sums, v),
            Rule::Literal => apply_rule(self.m_max, rule, v, |i| sums.quad(&self.q.at(i - 1))),
        }
    }

    /// [`Rule::First`] without the serial dependency of a running maximum
    /// through every step: `sigma` eight steps at a time; a block that passes
    /// entirely only updates eight independent maxima; the block that fails,
    /// and the tail, go one step at a time as in [`apply_rule`]. Same `m`,
    /// same `margin` bits: each `sigma_i` is the same expression, and the
    /// maximum of the passed prefix is exact in any order (every value in
    /// it is finite and `<= 0`) except for which zero a `+0`/`-0` tie picks,
    /// so a zero maximum is recomputed in the original order.
    fn decide_first(&self, sums: &ErrorSums, v: f64) -> Decision {
        const W: usize = 8;
        let n = self.m_max;
        let (ee, ed, dd) = (&self.q.ee[..n], &self.q.ed[..n], &self.q.dd[..n]);
        let (s_ee, s_ed, s_dd) = (sums.s_ee, sums.s_ed, sums.s_dd);
        let sigma = |k: usize| ee[k] * s_ee + ed[k] * s_ed + dd[k] * s_dd;
        let mut lanes = [f64::NEG_INFINITY; W];
        let mut i = 0;
        let blocks = ee.chunks_exact(W).zip(ed.chunks_exact(W)).zip(dd.chunks_exact(W));
        for ((a, b), c) in blocks {
            let (a, b, c): (&[f64; W], &[f64; W], &[f64; W]) =
                (a.try_into().unwrap(), b.try_into().unwrap(), c.try_into().unwrap());
            let s: [f64; W] = std::array::from_fn(|l| a[l] * s_ee + b[l] * s_ed + c[l] * s_dd);
            // One branch per block; NaN fails `<=`.
            if !s.iter().fold(true, |all, &x| all & (x <= 0.0)) {
                break;
            }
            for (m, x) in lanes.iter_mut().zip(s) {
                // No NaN here (checked above): a plain select.
                if x > *m {
                    *m = x;
                }
            }
            i += W;
        }
        let mut worst = lanes.iter().fold(f64::NEG_INFINITY, |w, &x| if x > w { x } else { w });
        let mut m = i;
        while i < n {
            let s = sigma(i);
            // A violation, or NaN (which fails every test).
            if s > 0.0 || s.is_nan() {
                break;
            }
            worst = worst.max(s);
            i += 1;
            m = i;
        }
        if m == 0 {
            // Nothing passed: the minimum hold, reporting its own violation.
            m = 1;
            worst = sigma(0);
        } else if worst == 0.0 && v != 0.0 {
            // A zero maximum: take the sign of zero the one-step order gives
            // (the margin shows it; at V = 0 the margin is 0 regardless).
            worst = (0..m).fold(f64::NEG_INFINITY, |w, k| w.max(sigma(k)));
        }
        let margin = if v == 0.0 { 0.0 } else { -worst / v };
        Decision { m: m as u32, v, margin }
    }
}

/// `Q_i` coefficients `[q11, 2 q12, q22]` as three arrays (index `i - 1`).
#[derive(Debug, Clone, PartialEq)]
struct Coeffs {
    ee: [f64; MAX_HORIZON],
    ed: [f64; MAX_HORIZON],
    dd: [f64; MAX_HORIZON],
}

impl Coeffs {
    #[inline]
    fn at(&self, k: usize) -> [f64; 3] {
        [self.ee[k], self.ed[k], self.dd[k]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocked First rule against the one-step-at-a-time definition,
    /// bit for bit, on every horizon (block boundaries and tails) and on
    /// errors that fail at every position, pass entirely, or are NaN/zero.
    #[test]
    fn blocked_first_rule_is_the_definition() {
        let design = LinearDesign::default();
        let mut s: u64 = 0x2545_F491_4F6C_DD1D;
        let mut uniform = move || {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        };
        let mut xis: Vec<[f64; 12]> = vec![[0.0; 12], [f64::NAN; 12], [1e-300; 12]];
        for _ in 0..3000 {
            let r = 1.5 * (uniform() + 1.0);
            let scale = 10f64.powf(3.0 * uniform());
            let noise = 0.2 * (uniform() + 1.0);
            let mut xi = [0.0; 12];
            for c in xi.chunks_exact_mut(2) {
                c[0] = scale * uniform();
                c[1] = -r * c[0] + noise * scale * uniform();
            }
            xis.push(xi);
        }
        let mut m_seen = std::collections::BTreeSet::new();
        for reference in [
            Reference::ClosedLoop,
            Reference::Exp { lambda: 3.0 },
            Reference::Exp { lambda: 40.0 },
        ] {
            for m_max in 1..=MAX_HORIZON {
                let table = TriggerTable::new(&design, reference, m_max).unwrap();
                for xi in &xis {
                    let sums = ErrorSums::from_xi(xi);
                    let v = table.v(&sums);
                    let want = apply_rule(m_max, Rule::First, v, |i| table.sigma(&sums, i));
                    let got = table.decide(xi, Rule::First);
                    assert_eq!(got.m, want.m, "{reference} m_max {m_max} {xi:?}");
                    assert_eq!(got.v.to_bits(), want.v.to_bits());
                    assert_eq!(
                        got.margin.to_bits(),
                        want.margin.to_bits(),
                        "{reference} m_max {m_max} {xi:?}"
                    );
                    if m_max == MAX_HORIZON {
                        m_seen.insert(got.m);
                    }
                }
            }
        }
        // Failures at many positions were exercised, not just 1 and M_max.
        assert!(m_seen.len() > 10, "{m_seen:?}");
    }
}
