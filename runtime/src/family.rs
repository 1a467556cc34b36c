//! Scenario families: random but reproducible scenarios for held-out
//! evaluation (`selftrig scenario generate --family NAME --seed N`).
//!
//! A family is an embedded base scenario (its trajectory, gains and timing)
//! with gusts and model mismatch drawn from documented ranges by a seeded
//! generator, so that a trigger policy can be tuned on some seeds (training:
//! [`TRAIN_SEEDS`]) and judged on others it never saw ([`TEST_SEEDS`]).
//!
//! | family | base | gusts | mismatch |
//! |---|---|---|---|
//! | `gusty-hover` | gusty-hover | yes | body |
//! | `gusty-slow-helix` | gusty-slow-helix | yes | body |
//! | `gusty-paper-helix` | paper-helix (its perturbation at 6 s kept) | yes, from the onset | drag only |
//! | `mismatch-helix` | gusty-slow-helix | none | body, wider inertia, offset torque |
//!
//! Ranges (all uniform):
//! - gusts: the first starts 0.1-1.5 s after the onset, each next one
//!   1.0-3.5 s after the previous ended, while it ends before the run does;
//!   length 0.25-0.9 s; peak strength 0.4-1.6 x (0.5 m/s^2 linear, 0.5
//!   rad/s^2 angular), one factor per gust, each direction uniform on the
//!   sphere (linear and angular drawn apart);
//! - body mismatch: true mass within +-8 % of the nominal 6 kg, each
//!   inertia axis within +-8 % (+-15 % for `mismatch-helix`), linear drag
//!   0-0.3 N s/m and rotational drag 0-0.1 N m s per axis, and for
//!   `mismatch-helix` an offset torque of +-0.05 N m per axis;
//! - the trajectory, gains, tick and the nominal model are the base's; the
//!   trigger is `adaptive` with its defaults (frozen on training seeds).
//!
//! The same family and seed give the same TOML on every machine: the
//! generator is a fixed SplitMix64 stream, not a library RNG whose output
//! may change between versions.

use crate::scenario::{GustSection, PolicyKind, Scenario, ScenarioError};
use selftrig_scheduler::adaptive;
use std::fmt;
use std::ops::Range;
use std::str::FromStr;

/// Seeds for choosing parameters and defaults.
pub const TRAIN_SEEDS: Range<u64> = 0..100;
/// Seeds for reporting results (1000 and up); the first 20 by default.
pub const TEST_SEEDS: Range<u64> = 1000..1020;

/// Peak gust accelerations at strength 1: m/s^2 (linear), rad/s^2 (angular).
const GUST_LINEAR: f64 = 0.5;
const GUST_ANGULAR: f64 = 0.5;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
/// A scenario family: an embedded base scenario and what its seeds draw
/// (the table in the module docs).
pub enum Family {
    /// `gusty-hover`: hover, gusts, body mismatch.
    GustyHover,
    /// `gusty-slow-helix`: the slow helix, gusts, body mismatch.
    GustySlowHelix,
    /// `gusty-paper-helix`: the paper's helix and its perturbation, gusts
    /// from the onset, drag mismatch only.
    GustyPaperHelix,
    /// `mismatch-helix`: the slow helix, no gusts, wider body mismatch and
    /// an offset torque.
    MismatchHelix,
}

impl Family {
    /// Every family, in report order.
    pub const ALL: [Family; 4] = [
        Family::GustyHover,
        Family::GustySlowHelix,
        Family::GustyPaperHelix,
        Family::MismatchHelix,
    ];

    /// The name used by `selftrig scenario generate --family` and `selftrig eval --family`.
    pub const fn name(self) -> &'static str {
        match self {
            Family::GustyHover => "gusty-hover",
            Family::GustySlowHelix => "gusty-slow-helix",
            Family::GustyPaperHelix => "gusty-paper-helix",
            Family::MismatchHelix => "mismatch-helix",
        }
    }

    /// Whether the family has gusts (the "gust families" of the goals).
    pub const fn has_gusts(self) -> bool {
        !matches!(self, Family::MismatchHelix)
    }

    /// The embedded scenario the family draws around.
    pub const fn base(self) -> &'static str {
        match self {
            Family::GustyHover => "gusty-hover",
            Family::GustySlowHelix | Family::MismatchHelix => "gusty-slow-helix",
            Family::GustyPaperHelix => "paper-helix",
        }
    }
}

impl fmt::Display for Family {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a string is not a [`Family`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown scenario family {0:?} (expected one of gusty-hover, gusty-slow-helix, gusty-paper-helix, mismatch-helix)"
)]
pub struct UnknownFamily(pub String);

impl FromStr for Family {
    type Err = UnknownFamily;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Family::ALL
            .into_iter()
            .find(|f| f.name() == s.trim())
            .ok_or_else(|| UnknownFamily(s.to_string()))
    }
}

/// SplitMix64 (Steele, Lea, Flood 2014): tiny, fixed, good enough to draw
/// a few dozen parameters.
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi), rounded to 4 decimals so the TOML stays readable.
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        round4(lo + (hi - lo) * u)
    }

    /// A uniform direction on the unit sphere (Archimedes: z uniform in
    /// [-1, 1], azimuth uniform), scaled by `len`.
    fn direction(&mut self, len: f64) -> [f64; 3] {
        let z = self.uniform(-1.0, 1.0);
        let phi = self.uniform(0.0, std::f64::consts::TAU);
        let r = (1.0 - z * z).max(0.0).sqrt();
        [r * phi.cos(), r * phi.sin(), z].map(|c| round4(c * len))
    }
}

fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

/// The scenario of `family` and `seed`, validated.
pub fn generate(family: Family, seed: u64) -> Result<Scenario, ScenarioError> {
    let text = generate_toml(family, seed)?;
    Scenario::parse(&text, &format!("<{family} seed {seed}>"))
}

/// The TOML of [`generate`]: a complete scenario file with a header saying
/// where it came from.
pub fn generate_toml(family: Family, seed: u64) -> Result<String, ScenarioError> {
    let mut s = Scenario::load(family.base())?;
    // One stream per (family, seed): the family's index moves the start so
    // that seed 3 of two families are unrelated draws.
    let mut rng = SplitMix(seed ^ (0xA076_1D64_78BD_642F_u64.wrapping_mul(family as u64 + 1)));
    let nominal = s.nominal.clone();
    let p = &mut s.plant;
    let mut notes = Vec::new();
    if family != Family::GustyPaperHelix {
        let spread = if family == Family::MismatchHelix { 0.15 } else { 0.08 };
        p.mass = round4(nominal.mass * (1.0 + rng.uniform(-0.08, 0.08)));
        p.inertia_diag = nominal
            .inertia_diag
            .map(|i| round4(i * (1.0 + rng.uniform(-spread, spread))));
        notes.push(format!("mass {} kg, inertia {:?}", p.mass, p.inertia_diag));
    }
    p.drag_force_diag = [(); 3].map(|_| rng.uniform(0.0, 0.3));
    p.drag_torque_diag = [(); 3].map(|_| rng.uniform(0.0, 0.1));
    notes.push(format!(
        "drag {:?} N s/m, {:?} N m s",
        p.drag_force_diag, p.drag_torque_diag
    ));
    if family == Family::MismatchHelix {
        p.offset_torque = [(); 3].map(|_| rng.uniform(-0.05, 0.05));
        notes.push(format!("offset torque {:?} N m", p.offset_torque));
    }
    s.gusts.clear();
    if family.has_gusts() {
        let mut t = s.perturbation.onset_s + rng.uniform(0.1, 1.5);
        loop {
            let len = rng.uniform(0.25, 0.9);
            if t + len >= s.duration_s {
                break;
            }
            let k = rng.uniform(0.4, 1.6);
            s.gusts.push(GustSection {
                start_s: round4(t),
                duration_s: len,
                linear: rng.direction(k * GUST_LINEAR),
                angular: rng.direction(k * GUST_ANGULAR),
            });
            t += len + rng.uniform(1.0, 3.5);
        }
        notes.push(format!("{} gusts", s.gusts.len()));
    }
    // The recommended policy with its defaults, which were frozen on
    // training seeds (selftrig_scheduler::adaptive), not on this scenario.
    s.trigger.policy = PolicyKind::Adaptive;
    s.trigger.m_max = adaptive::DEFAULT_M_MAX;
    s.trigger.tol_pos_m = adaptive::DEFAULT_TOL_POS_M;
    s.trigger.tol_att_rad = adaptive::DEFAULT_TOL_ATT_RAD;
    s.name = format!("{family}-{seed}");
    s.description = format!("{} family, seed {seed}: {}", family, notes.join("; "));
    let body = toml::to_string(&s).map_err(|e| ScenarioError::Unreadable {
        source_name: s.name.clone(),
        reason: format!("cannot serialise: {e}"),
    })?;
    Ok(format!(
        "# Generated by `selftrig scenario generate --family {family} --seed {seed}` from the\n\
         # embedded `{base}` (ranges: runtime/src/family.rs). Seeds 0-99 are for\n\
         # tuning, 1000 and up for reporting.\n{body}",
        base = family.base()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_text_other_seed_other_draws() {
        for f in Family::ALL {
            let a = generate_toml(f, 7).unwrap();
            assert_eq!(a, generate_toml(f, 7).unwrap(), "{f}");
            assert_ne!(a, generate_toml(f, 8).unwrap(), "{f}");
        }
        // Two families with one seed are different draws, not one.
        let d = |f| generate(f, 3).unwrap().plant.drag_force_diag;
        assert_ne!(d(Family::GustyHover), d(Family::GustySlowHelix));
    }

    #[test]
    fn draws_stay_in_the_documented_ranges() {
        for f in Family::ALL {
            for seed in (0..40).chain(1000..1040) {
                let s = generate(f, seed).unwrap();
                let p = &s.plant;
                if f == Family::GustyPaperHelix {
                    assert_eq!(p.mass, s.nominal.mass);
                    assert!(s.perturbation.mass.is_some(), "the paper's perturbation stays");
                } else {
                    assert!(
                        (p.mass / s.nominal.mass - 1.0).abs() <= 0.08 + 1e-4,
                        "{f} {seed}: {}",
                        p.mass
                    );
                }
                assert!(p.drag_force_diag.iter().all(|d| (0.0..=0.3).contains(d)));
                assert!(p.drag_torque_diag.iter().all(|d| (0.0..=0.1).contains(d)));
                assert_eq!(s.gusts.is_empty(), !f.has_gusts(), "{f} {seed}");
                for g in &s.gusts {
                    assert!((0.25..=0.9).contains(&g.duration_s));
                    assert!(g.start_s > s.perturbation.onset_s && g.start_s + g.duration_s < s.duration_s);
                    let n = g.linear.iter().map(|v| v * v).sum::<f64>().sqrt();
                    assert!((0.4 * 0.5 - 1e-3..=1.6 * 0.5 + 1e-3).contains(&n), "{n}");
                }
                if f.has_gusts() {
                    assert!(s.gusts.len() >= 2, "{f} {seed}: {} gusts", s.gusts.len());
                }
            }
        }
    }

    #[test]
    fn family_names_round_trip() {
        for f in Family::ALL {
            assert_eq!(f.name().parse::<Family>(), Ok(f));
        }
        assert!("gusty".parse::<Family>().is_err());
    }
}
