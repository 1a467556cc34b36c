//! Per-channel linear design: gains, Lyapunov matrix `P2`, decay rate
//! `lambda_o` and the held-input transition `M_a = expm(H_a dT)`.
//!
//! Every output channel is the same double integrator `A2 = [[0,1],[0,0]]`,
//! `B2 = [0;1]` under the same gain `k`, so one 2x2 design describes the
//! whole 12-dimensional error system (`P = I6 (x) P2`).

use nalgebra::{Matrix2, Matrix4, Vector2};
use thiserror::Error;

/// Default per-channel gain `[k_e, k_edot]` (paper section 6).
pub const DEFAULT_K: [f64; 2] = [-6.3, -5.0];
/// Default controller tick in seconds.
pub const DEFAULT_DT: f64 = 0.002;

/// Errors from building a design, a trigger table or the literal form.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum DesignError {
    /// A gain is NaN or infinite.
    #[error("gain k = {k:?} is not finite")]
    NonFiniteGain {
        /// The rejected gain.
        k: [f64; 2],
    },
    /// `Acl = A2 + B2 k` has a pole with non-negative real part.
    #[error("gain does not make Acl Hurwitz: poles {poles:?} (need k0 < 0 and k1 < 0)")]
    NotHurwitz {
        /// Poles of `Acl` as (re, im).
        poles: [(f64, f64); 2],
    },
    /// The tick is zero, negative or not finite.
    #[error("tick dt = {dt} must be positive and finite")]
    InvalidDt {
        /// The rejected tick.
        dt: f64,
    },
    /// `m_max` outside `1..=MAX_HORIZON`.
    #[error("m_max = {m_max} must be in 1..={max}")]
    HorizonOutOfRange {
        /// The rejected horizon.
        m_max: usize,
        /// The cap (`MAX_HORIZON`).
        max: usize,
    },
    /// The exp reference rate is negative or not finite.
    #[error("reference rate lambda = {lambda} must be finite and >= 0")]
    InvalidLambda {
        /// The rejected rate.
        lambda: f64,
    },
}

/// The per-channel linear design shared by all six channels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearDesign {
    k: [f64; 2],
    dt: f64,
    acl: Matrix2<f64>,
    p2: Matrix2<f64>,
    lambda_o: f64,
    poles: [(f64, f64); 2],
    h_a: Matrix4<f64>,
    m_a: Matrix4<f64>,
}

impl Default for LinearDesign {
    fn default() -> Self {
        // The defaults are Hurwitz and dt > 0, so this cannot fail.
        Self::new(DEFAULT_K, DEFAULT_DT).expect("default design is valid")
    }
}

impl LinearDesign {
    /// Builds the design for gain `k` (so `nu = ydd_d + k[0] e + k[1] e_dot`)
    /// and tick `dt` seconds.
    pub fn new(k: [f64; 2], dt: f64) -> Result<Self, DesignError> {
        if !k.iter().all(|v| v.is_finite()) {
            return Err(DesignError::NonFiniteGain { k });
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(DesignError::InvalidDt { dt });
        }
        let poles = poles_of(k);
        // Characteristic polynomial s^2 - k1 s - k0: Hurwitz iff k0 < 0 and
        // k1 < 0; checking the poles directly also rejects the marginal cases.
        if !(poles[0].0 < 0.0 && poles[1].0 < 0.0 && k[0] < 0.0 && k[1] < 0.0) {
            return Err(DesignError::NotHurwitz { poles });
        }
        let acl = Matrix2::new(0.0, 1.0, k[0], k[1]);
        let p2 = lyapunov_p2(k);
        let lambda_o = 1.0 / sym2_lambda_max(&p2);
        let h_a = h_a_of(&acl, k);
        let m_a = (h_a * dt).exp();
        Ok(Self {
            k,
            dt,
            acl,
            p2,
            lambda_o,
            poles,
            h_a,
            m_a,
        })
    }

    /// Gain `[k_e, k_edot]`.
    pub fn k(&self) -> [f64; 2] {
        self.k
    }

    /// Tick in seconds.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// `Acl = [[0,1],[k0,k1]]`.
    pub fn acl(&self) -> Matrix2<f64> {
        self.acl
    }

    /// `P2` solving `Acl^T P2 + P2 Acl = -I`.
    pub fn p2(&self) -> Matrix2<f64> {
        self.p2
    }

    /// `1 / lambda_max(P2)`: the decay rate of `V` the continuous loop guarantees.
    pub fn lambda_o(&self) -> f64 {
        self.lambda_o
    }

    /// Poles of `Acl` as (re, im); complex pairs come as (+im, -im).
    pub fn poles(&self) -> [(f64, f64); 2] {
        self.poles
    }

    /// `H_a = [[Acl, B2 k], [-Acl, -B2 k]]` (4x4, state `[xi; e]`).
    pub fn h_a(&self) -> Matrix4<f64> {
        self.h_a
    }

    /// `M_a = expm(H_a dT)`.
    pub fn m_a(&self) -> Matrix4<f64> {
        self.m_a
    }

    /// `Phi_i = S M_a^i S^T`: `xi(t_k + i dT) = Phi_i xi_k` under the held input.
    pub fn phi(&self, i: u32) -> Matrix2<f64> {
        let m = self.m_a.pow(i);
        m.fixed_view::<2, 2>(0, 0).into_owned()
    }

    /// `Phi(tau) = S e^(H_a tau) S^T` in closed form.
    ///
    /// `H_a = U V` with `U = [I; -I]`, `V = [Acl, B2 k]` and `V U = A2`, so
    /// `H_a^n = U A2^(n-1) V` and `A2^2 = 0` make `H_a^3 = 0`: the series
    /// `I + H_a tau + H_a^2 tau^2 / 2` is exact, i.e.
    /// `Phi(tau) = I + tau Acl + tau^2/2 A2 Acl` (the held input integrated
    /// through the double integrator).
    pub fn phi_at(&self, tau: f64) -> Matrix2<f64> {
        let a2 = Matrix2::new(0.0, 1.0, 0.0, 0.0);
        Matrix2::identity() + self.acl * tau + a2 * self.acl * (0.5 * tau * tau)
    }

    /// `V_c = xi_c^T P2 xi_c` for one channel.
    pub fn v_channel(&self, xi_c: Vector2<f64>) -> f64 {
        xi_c.dot(&(self.p2 * xi_c))
    }
}

/// Poles of `s^2 - k1 s - k0`.
fn poles_of(k: [f64; 2]) -> [(f64, f64); 2] {
    let disc = k[1] * k[1] + 4.0 * k[0];
    if disc >= 0.0 {
        let r = disc.sqrt();
        [(0.5 * (k[1] + r), 0.0), (0.5 * (k[1] - r), 0.0)]
    } else {
        let w = 0.5 * (-disc).sqrt();
        [(0.5 * k[1], w), (0.5 * k[1], -w)]
    }
}

/// Closed-form solution of `Acl^T P + P Acl = -I` for `Acl = [[0,1],[k0,k1]]`.
///
/// With `P = [[a,b],[b,c]]` the three independent entries read
/// `2 k0 b = -1`, `a + k1 b + k0 c = 0`, `2 (b + k1 c) = -1`.
fn lyapunov_p2(k: [f64; 2]) -> Matrix2<f64> {
    let b = -0.5 / k[0];
    let c = (-0.5 - b) / k[1];
    let a = -k[0] * c - k[1] * b;
    Matrix2::new(a, b, b, c)
}

fn h_a_of(acl: &Matrix2<f64>, k: [f64; 2]) -> Matrix4<f64> {
    // B2 k = [[0,0],[k0,k1]].
    let bk = Matrix2::new(0.0, 0.0, k[0], k[1]);
    let mut h = Matrix4::zeros();
    h.fixed_view_mut::<2, 2>(0, 0).copy_from(acl);
    h.fixed_view_mut::<2, 2>(0, 2).copy_from(&bk);
    h.fixed_view_mut::<2, 2>(2, 0).copy_from(&(-acl));
    h.fixed_view_mut::<2, 2>(2, 2).copy_from(&(-bk));
    h
}

/// Largest eigenvalue of a symmetric 2x2 matrix (uses the symmetrised
/// off-diagonal, so tiny asymmetry from round-off is harmless).
pub fn sym2_lambda_max(m: &Matrix2<f64>) -> f64 {
    let a = m[(0, 0)];
    let c = m[(1, 1)];
    let b = 0.5 * (m[(0, 1)] + m[(1, 0)]);
    let mean = 0.5 * (a + c);
    let half = 0.5 * (a - c);
    mean + half.hypot(b)
}
