//! Scenario families: random but reproducible scenarios for held-out
//! evaluation (`selftrig scenario generate --family NAME --seed N`).
//!
//! A family is an embedded base scenario (its trajectory, gains and timing)
//! with gusts and model mismatch drawn from documented ranges by a seeded
//! generator, so that a trigger policy can be tuned on some seeds (training:
//! [`TRAIN_SEEDS`]) and judged on others it never saw ([`TEST_SEEDS`];
//! [`RETIRED_SEEDS`] were looked at in earlier rounds).
//!
//! | family | base | gusts | mismatch |
//! |---|---|---|---|
//! | `gusty-hover` | gusty-hover | yes | body |
//! | `gusty-slow-helix` | gusty-slow-helix | yes | body |
//! | `gusty-paper-helix` | paper-helix (its perturbation at 6 s kept) | yes, from the onset | drag only |
//! | `mismatch-helix` | gusty-slow-helix, window from a drawn onset | none | body, wider inertia, offset torque; a slung payload from the onset |
//! | `gusty-drag-helix` | paper-helix (its perturbation at 6 s kept: a drifting helix) | yes, from the onset | rotor drag (the range a real multirotor has), rotational drag |
//!
//! The ranges (all uniform) are the constants of [`RANGES`]; `docs/scenarios.md`
//! lists them as [`ranges_markdown`] renders them (a test keeps the two equal).
//! The trajectory, gains, tick and the nominal model are the base's; the
//! trigger is `adaptive` with its defaults (frozen on training seeds).
//!
//! The same family and seed give the same TOML on every machine: the
//! generator is a fixed SplitMix64 stream, not a library RNG whose output
//! may change between versions.

use crate::scenario::{GustSection, MassSection, PerturbationSection, PolicyKind, Scenario, ScenarioError};
use selftrig_scheduler::adaptive;
use std::fmt;
use std::ops::Range;
use std::str::FromStr;

/// Seeds for choosing parameters and defaults.
pub const TRAIN_SEEDS: Range<u64> = 0..100;
/// Seeds for reporting results (7000 and up); the first 20 by default,
/// the same for every family.
pub const TEST_SEEDS: Range<u64> = 7000..7020;
/// Test seeds of earlier rounds, looked at while the families and the
/// policy changed, so retired: 1000-1019, then 2000-2019 (and
/// `gusty-drag-helix`'s 4000-4019) once issue 24 changed `adaptive`,
/// then 5000-5019 once issue 24's section 1 changed it again, then
/// 6000-6019 once a step under a lock made it yield (issue 24).
/// 3000-3019 were run by a lost attempt at `gusty-drag-helix`.
pub const RETIRED_SEEDS: [Range<u64>; 6] = [1000..1020, 2000..2020, 3000..3020, 4000..4020, 5000..5020, 6000..6020];

/// The ranges the generator draws from (each `(lo, hi)` uniform).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ranges {
    /// Start of the first gust after the perturbation's onset, s.
    pub first_gust_after_onset_s: (f64, f64),
    /// Quiet time between the end of one gust and the start of the next, s.
    pub gust_gap_s: (f64, f64),
    /// Length of a gust (a half-sine: zero at both ends), s.
    pub gust_length_s: (f64, f64),
    /// Peak strength of a gust, as a factor of [`Ranges::gust_linear`] and
    /// [`Ranges::gust_angular`] (one factor per gust).
    pub gust_strength: (f64, f64),
    /// Peak linear gust acceleration at strength 1, m/s^2 (direction uniform on the sphere).
    pub gust_linear: f64,
    /// Peak angular gust acceleration at strength 1, rad/s^2 (direction drawn apart from the linear one).
    pub gust_angular: f64,
    /// True mass: nominal times `1 + u`, `u` in `+-mass_spread`.
    pub mass_spread: f64,
    /// True inertia, per axis: nominal times `1 + u`, `u` in `+-inertia_spread`.
    pub inertia_spread: f64,
    /// The same for `mismatch-helix`.
    pub mismatch_inertia_spread: f64,
    /// Linear drag per axis, N s/m: `0..drag_force_max` (light: the
    /// families of the first rounds).
    pub drag_force_max: f64,
    /// Linear (rotor) drag per axis of `gusty-drag-helix`, N s/m.
    pub rotor_drag_force: (f64, f64),
    /// Rotational drag per axis, N m s: `0..drag_torque_max`.
    pub drag_torque_max: f64,
    /// Offset torque per axis of `mismatch-helix`, N m: `+-offset_torque_max`.
    pub offset_torque_max: f64,
    /// Onset of `mismatch-helix`, s: the scored window [onset, end] opens
    /// after the start transient, when the slung payload starts to swing.
    pub mismatch_onset_s: (f64, f64),
    /// Amplitude of the mass the rotors carry swinging about the true mass
    /// from the onset on (a slung or sloshing payload), kg.
    pub payload_swing_kg: (f64, f64),
    /// Angular frequency of that swing, rad/s.
    pub payload_swing_rad_s: (f64, f64),
}

/// The ranges of every family (see the module doc for which family uses which).
pub const RANGES: Ranges = Ranges {
    first_gust_after_onset_s: (0.1, 1.5),
    gust_gap_s: (1.0, 3.5),
    gust_length_s: (0.25, 0.9),
    gust_strength: (0.4, 1.6),
    gust_linear: 0.5,
    gust_angular: 0.5,
    mass_spread: 0.08,
    inertia_spread: 0.08,
    mismatch_inertia_spread: 0.15,
    drag_force_max: 0.3,
    // Rotor drag (blade flapping and induced drag) makes a multirotor's
    // horizontal drag roughly linear in airspeed, with coefficients per
    // unit mass of the order of 0.1-0.5 1/s identified on small vehicles;
    // times the nominal 6 kg. The upper end is 10x the light range.
    rotor_drag_force: (0.6, 3.0),
    drag_torque_max: 0.1,
    offset_torque_max: 0.05,
    mismatch_onset_s: (5.0, 8.0),
    payload_swing_kg: (0.1, 0.4),
    payload_swing_rad_s: (0.5, 2.0),
};

/// The table of [`RANGES`] as `docs/scenarios.md` shows it.
pub fn ranges_markdown() -> String {
    let r = RANGES;
    let pm = |x: f64| format!("+-{} %", x * 100.0);
    let span = |(lo, hi): (f64, f64)| format!("{lo} - {hi}");
    let (k_lo, k_hi) = r.gust_strength;
    // A half-sine's steepest onset, pi A / L, over the drawn A and L.
    let jerk = |a: f64, l: f64| std::f64::consts::PI * a / l;
    let rows = [
        (
            "first gust after the onset",
            span(r.first_gust_after_onset_s),
            "s",
            "gust families",
        ),
        (
            "gap between gusts (end to next start)",
            span(r.gust_gap_s),
            "s",
            "gust families",
        ),
        ("gust length (half-sine)", span(r.gust_length_s), "s", "gust families"),
        ("gust strength factor", span(r.gust_strength), "", "gust families"),
        (
            "peak linear gust",
            format!("{} - {}", k_lo * r.gust_linear, k_hi * r.gust_linear),
            "m/s^2, direction uniform on the sphere",
            "gust families",
        ),
        (
            "peak angular gust",
            format!("{} - {}", k_lo * r.gust_angular, k_hi * r.gust_angular),
            "rad/s^2, direction uniform, apart from the linear one",
            "gust families",
        ),
        (
            "steepest linear onset pi A / L",
            format!(
                "{:.2} - {:.2}",
                jerk(k_lo * r.gust_linear, r.gust_length_s.1),
                jerk(k_hi * r.gust_linear, r.gust_length_s.0)
            ),
            "m/s^3 (follows from the rows above)",
            "gust families",
        ),
        (
            "true mass / nominal (6 kg)",
            pm(r.mass_spread),
            "",
            "all but gusty-paper-helix, gusty-drag-helix",
        ),
        (
            "true inertia / nominal, per axis",
            pm(r.inertia_spread),
            "",
            "gusty-hover, gusty-slow-helix",
        ),
        (
            "true inertia / nominal, per axis",
            pm(r.mismatch_inertia_spread),
            "",
            "mismatch-helix",
        ),
        (
            "linear drag, per axis",
            format!("0 - {}", r.drag_force_max),
            "N s/m",
            "all but gusty-drag-helix",
        ),
        (
            "rotor drag, per axis (0.1 - 0.5 1/s times the nominal 6 kg)",
            span(r.rotor_drag_force),
            "N s/m",
            "gusty-drag-helix",
        ),
        (
            "rotational drag, per axis",
            format!("0 - {}", r.drag_torque_max),
            "N m s",
            "all",
        ),
        (
            "offset torque, per axis",
            format!("+-{}", r.offset_torque_max),
            "N m",
            "mismatch-helix",
        ),
        ("onset (window start)", span(r.mismatch_onset_s), "s", "mismatch-helix"),
        (
            "payload swing: carried mass amplitude",
            span(r.payload_swing_kg),
            "kg, from the onset, continuous at it",
            "mismatch-helix",
        ),
        (
            "payload swing: angular frequency",
            span(r.payload_swing_rad_s),
            "rad/s",
            "mismatch-helix",
        ),
    ];
    let mut s = String::from("| quantity | range | unit | families |\n|---|---|---|---|\n");
    for (what, range, unit, fams) in rows {
        s.push_str(&format!("| {what} | {range} | {unit} | {fams} |\n"));
    }
    s
}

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
    /// `gusty-drag-helix`: the paper's drifting helix and its perturbation,
    /// gusts from the onset, rotor drag of a real multirotor.
    GustyDragHelix,
}

impl Family {
    /// Every family, in report order.
    pub const ALL: [Family; 5] = [
        Family::GustyHover,
        Family::GustySlowHelix,
        Family::GustyPaperHelix,
        Family::MismatchHelix,
        Family::GustyDragHelix,
    ];

    /// The name used by `selftrig scenario generate --family` and `selftrig eval --family`.
    pub const fn name(self) -> &'static str {
        match self {
            Family::GustyHover => "gusty-hover",
            Family::GustySlowHelix => "gusty-slow-helix",
            Family::GustyPaperHelix => "gusty-paper-helix",
            Family::MismatchHelix => "mismatch-helix",
            Family::GustyDragHelix => "gusty-drag-helix",
        }
    }

    /// The seeds results are reported on ([`TEST_SEEDS`], every family's).
    pub const fn test_seeds(self) -> Range<u64> {
        TEST_SEEDS
    }

    /// The paper helix's perturbation is kept: mass and inertia are the
    /// paper's, not drawn.
    const fn paper_body(self) -> bool {
        matches!(self, Family::GustyPaperHelix | Family::GustyDragHelix)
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
            Family::GustyPaperHelix | Family::GustyDragHelix => "paper-helix",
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
    "unknown scenario family {0:?} (expected one of gusty-hover, gusty-slow-helix, gusty-paper-helix, mismatch-helix, gusty-drag-helix)"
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
pub(crate) struct SplitMix(pub(crate) u64);

impl SplitMix {
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi), rounded to 4 decimals so the TOML stays readable.
    pub(crate) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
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
    if !family.paper_body() {
        let spread = if family == Family::MismatchHelix {
            RANGES.mismatch_inertia_spread
        } else {
            RANGES.inertia_spread
        };
        p.mass = round4(nominal.mass * (1.0 + rng.uniform(-RANGES.mass_spread, RANGES.mass_spread)));
        p.inertia_diag = nominal
            .inertia_diag
            .map(|i| round4(i * (1.0 + rng.uniform(-spread, spread))));
        notes.push(format!("mass {} kg, inertia {:?}", p.mass, p.inertia_diag));
    }
    p.drag_force_diag = if family == Family::GustyDragHelix {
        let (lo, hi) = RANGES.rotor_drag_force;
        [(); 3].map(|_| rng.uniform(lo, hi))
    } else {
        [(); 3].map(|_| rng.uniform(0.0, RANGES.drag_force_max))
    };
    p.drag_torque_diag = [(); 3].map(|_| rng.uniform(0.0, RANGES.drag_torque_max));
    notes.push(format!(
        "drag {:?} N s/m, {:?} N m s",
        p.drag_force_diag, p.drag_torque_diag
    ));
    if family == Family::MismatchHelix {
        let o = RANGES.offset_torque_max;
        p.offset_torque = [(); 3].map(|_| rng.uniform(-o, o));
        notes.push(format!("offset torque {:?} N m", p.offset_torque));
        // The window opens after the start transient (its tail is below
        // 0.05 mm after 5 s): from the onset on the carried mass swings,
        // m(t) = m + A (sin(w t) - sin(w t0)), continuous at the onset t0
        // so that no step decides the score by where it falls between two
        // samples (the schema's mass is offset + amplitude sin(w t)).
        let (lo, hi) = RANGES.mismatch_onset_s;
        let onset = rng.uniform(lo, hi);
        let (lo, hi) = RANGES.payload_swing_kg;
        let amplitude = rng.uniform(lo, hi);
        let (lo, hi) = RANGES.payload_swing_rad_s;
        let frequency = rng.uniform(lo, hi);
        s.perturbation = PerturbationSection {
            onset_s: onset,
            mass: Some(MassSection {
                offset: round4(p.mass - amplitude * (frequency * onset).sin()),
                amplitude,
                frequency,
            }),
            inertia_diag: None,
            disturbance: None,
        };
        notes.push(format!(
            "from {onset} s the carried mass swings by {amplitude} kg at {frequency} rad/s"
        ));
    }
    s.gusts.clear();
    if family.has_gusts() {
        let uniform = |rng: &mut SplitMix, (lo, hi): (f64, f64)| rng.uniform(lo, hi);
        let mut t = s.perturbation.onset_s + uniform(&mut rng, RANGES.first_gust_after_onset_s);
        loop {
            let len = uniform(&mut rng, RANGES.gust_length_s);
            if t + len >= s.duration_s {
                break;
            }
            let k = uniform(&mut rng, RANGES.gust_strength);
            s.gusts.push(GustSection {
                start_s: round4(t),
                duration_s: len,
                linear: rng.direction(k * RANGES.gust_linear),
                angular: rng.direction(k * RANGES.gust_angular),
            });
            t += len + uniform(&mut rng, RANGES.gust_gap_s);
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
         # tuning, {test} for reporting ({retired} are retired).\n{body}",
        test = family.test_seeds().start.to_string() + " and up",
        retired = retired_seeds_text(),
        base = family.base()
    ))
}

/// [`RETIRED_SEEDS`] as prose: `1000-1019, 2000-2019 and 3000-3019`.
fn retired_seeds_text() -> String {
    let ranges: Vec<String> = RETIRED_SEEDS
        .iter()
        .map(|r| format!("{}-{}", r.start, r.end - 1))
        .collect();
    match ranges.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} and {last}", rest.join(", ")),
        None => "none".into(),
    }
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
    fn a_generated_header_names_every_retired_range() {
        let header = generate_toml(Family::GustyHover, 7).unwrap();
        let first = header.lines().take(3).collect::<Vec<_>>().join(" ");
        assert!(
            first.contains("(1000-1019, 2000-2019, 3000-3019, 4000-4019, 5000-5019 and 6000-6019 are retired)"),
            "{first}"
        );
    }

    #[test]
    fn draws_stay_in_the_documented_ranges() {
        for f in Family::ALL {
            for seed in (0..40)
                .chain(2000..2040)
                .chain(4000..4040)
                .chain(5000..5040)
                .chain(6000..6040)
                .chain(7000..7040)
            {
                let s = generate(f, seed).unwrap();
                let p = &s.plant;
                if f.paper_body() {
                    assert_eq!(p.mass, s.nominal.mass);
                    assert!(s.perturbation.mass.is_some(), "the paper's perturbation stays");
                } else {
                    assert!(
                        (p.mass / s.nominal.mass - 1.0).abs() <= 0.08 + 1e-4,
                        "{f} {seed}: {}",
                        p.mass
                    );
                }
                let (lo, hi) = if f == Family::GustyDragHelix {
                    (0.6, 3.0)
                } else {
                    (0.0, 0.3)
                };
                assert!(p.drag_force_diag.iter().all(|d| (lo..=hi).contains(d)), "{f} {seed}");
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

    /// `mismatch-helix` scores the flight after the start transient: its
    /// onset is drawn inside the documented range and the run, and from it
    /// the carried mass swings within the drawn amplitude, starting from the
    /// true mass (no step at the onset); the gust families keep the base's
    /// onset.
    #[test]
    fn the_mismatch_window_opens_inside_the_flight_on_a_swinging_payload() {
        let r = RANGES;
        let mut onsets = Vec::new();
        for seed in (0..40).chain(2000..2040) {
            let s = generate(Family::MismatchHelix, seed).unwrap();
            let pe = &s.perturbation;
            assert!(
                (r.mismatch_onset_s.0..=r.mismatch_onset_s.1).contains(&pe.onset_s) && pe.onset_s < s.duration_s,
                "seed {seed}: onset {}",
                pe.onset_s
            );
            let m = pe.mass.as_ref().expect("a payload swing");
            assert!((r.payload_swing_kg.0..=r.payload_swing_kg.1).contains(&m.amplitude));
            assert!((r.payload_swing_rad_s.0..=r.payload_swing_rad_s.1).contains(&m.frequency));
            let at_onset = m.offset + m.amplitude * (m.frequency * pe.onset_s).sin();
            assert!(
                (at_onset - s.plant.mass).abs() < 1e-3,
                "seed {seed}: {at_onset} vs {}",
                s.plant.mass
            );
            assert!(pe.inertia_diag.is_none() && pe.disturbance.is_none());
            assert_eq!(
                generate_toml(Family::MismatchHelix, seed).unwrap(),
                generate_toml(Family::MismatchHelix, seed).unwrap()
            );
            onsets.push(pe.onset_s);
        }
        onsets.sort_by(f64::total_cmp);
        onsets.dedup();
        assert!(
            onsets.len() > 70,
            "the onset is drawn per seed: {} distinct",
            onsets.len()
        );
        for f in [Family::GustyHover, Family::GustySlowHelix] {
            let base = Scenario::load(f.base()).unwrap().perturbation.onset_s;
            assert_eq!(generate(f, 5).unwrap().perturbation.onset_s, base, "{f}");
        }
    }

    /// docs/scenarios.md shows the ranges the generator draws from, as
    /// [`ranges_markdown`] renders [`RANGES`]: change one, change both.
    #[test]
    fn the_scenario_docs_list_the_generators_ranges() {
        let doc = include_str!("../../docs/scenarios.md");
        let (begin, end) = (
            "<!-- ranges:begin (generated from runtime/src/family.rs) -->\n",
            "<!-- ranges:end -->",
        );
        let start = doc.find(begin).expect("docs/scenarios.md has the ranges markers") + begin.len();
        let stop = start + doc[start..].find(end).expect("ranges end marker");
        let expected = ranges_markdown();
        assert_eq!(
            doc[start..stop],
            expected,
            "docs/scenarios.md is stale; the table should read:\n{expected}"
        );
    }

    #[test]
    fn family_names_round_trip() {
        for f in Family::ALL {
            assert_eq!(f.name().parse::<Family>(), Ok(f));
        }
        assert!("gusty".parse::<Family>().is_err());
    }
}
