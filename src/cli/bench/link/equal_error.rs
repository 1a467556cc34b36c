//! The periodic baseline at a policy's equal error: the longest sampling
//! interval that tracks no worse than the policy did on the unlimited link.
//!
//! The periodic policies a user names, and periodic at the self-trigger's
//! equal rate, may all track much better than a policy they are compared
//! with: the paper's trigger flies gusty-hover at about 1 mm RMS, periodic
//! at its equal rate at 0.14 mm, and periodic every 45 ticks at about its
//! 1 mm, with a tenth of its messages. Only the last is the baseline at
//! equal error. It is found in process (sim clock, each command delayed by
//! the policy's own unlimited-link median end-to-end latency, so the sweep
//! sees the delay the flight saw): intervals 1 to [`MAX_INTERVAL`], the
//! longest whose perturbed position RMS is within the policy's. The bench
//! then flies it like every other policy, and judges it on that flight's
//! own RMS.

use crate::cli::common::{CliError, PolicyOpts};
use crate::cli::policy_choice::PolicyChoice;
use selftrig_runtime::inproc;
use selftrig_runtime::messages::MAX_HORIZON;
use selftrig_runtime::scenario::{PolicyKind, Scenario, MAX_COMMAND_LATENCY_US};

/// Longest interval swept, ticks: the eval's periodic curve ends there too
/// (and a command of that many ticks fits [`MAX_HORIZON`]).
pub const MAX_INTERVAL: usize = 50;
const _: () = assert!(MAX_INTERVAL <= MAX_HORIZON);

/// The longest interval of `curve` (interval, perturbed position RMS) whose
/// RMS is within `rms`; `None` when none is (or `rms` is not a number).
pub fn longest_within(curve: &[(usize, f64)], rms: f64) -> Option<usize> {
    curve
        .iter()
        .filter(|(_, r)| r.is_finite() && *r <= rms)
        .map(|&(k, _)| k)
        .max()
}

/// Perturbed position RMS (m) of periodic sampling every k ticks, k = 1 to
/// [`MAX_INTERVAL`], flying `scenario` in process with `base`'s settings and
/// `horizon` (the compared policy's), each command delayed by `latency_us`.
/// A run that leaves the controller's domain counts as infinitely worse.
pub fn periodic_curve(
    scenario: &Scenario,
    base: &PolicyOpts,
    horizon: Option<usize>,
    latency_us: f64,
) -> Result<Vec<(usize, f64)>, CliError> {
    let mut s = scenario.clone();
    // (the modelled latency the plant's command queue is sized for)
    s.graph.command_latency_us = latency_us.clamp(0.0, MAX_COMMAND_LATENCY_US);
    (1..=MAX_INTERVAL)
        .map(|k| {
            let spec = periodic(k, horizon).apply(base).resolve(&s)?;
            let rms = match inproc::simulate(&s, &spec) {
                Ok(out) if out.summary.bounded => out.summary.perturbed.pos_rms_m,
                Ok(_) | Err(selftrig_runtime::NodeError::Control { .. }) => f64::INFINITY,
                Err(e) => return Err(CliError::Run(format!("periodic every {k} ticks, in process: {e}"))),
            };
            Ok((k, rms))
        })
        .collect()
}

/// Periodic every `interval` ticks with `horizon`.
pub fn periodic(interval: usize, horizon: Option<usize>) -> PolicyChoice {
    PolicyChoice {
        interval: Some(interval),
        horizon,
        ..PolicyChoice::of(PolicyKind::Periodic)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_longest_interval_within_the_error_is_chosen() {
        let curve = [(1, 0.1), (2, 0.3), (3, 0.2), (4, 0.6), (5, f64::INFINITY)];
        assert_eq!(longest_within(&curve, 0.35), Some(3));
        assert_eq!(longest_within(&curve, 0.6), Some(4));
        assert_eq!(longest_within(&curve, 10.0), Some(4));
        assert_eq!(longest_within(&curve, 0.05), None);
        assert_eq!(longest_within(&curve, f64::NAN), None);
    }

    #[test]
    fn a_coarser_error_allows_a_longer_interval_in_process() {
        let scenario = Scenario::load("gusty-hover").unwrap();
        let mut s = scenario.clone();
        s.duration_s = 4.0;
        let curve = periodic_curve(&s, &PolicyOpts::default(), Some(10), 500.0).unwrap();
        assert_eq!(curve.len(), MAX_INTERVAL);
        let rms = |k: usize| curve[k - 1].1;
        // Sampling less often tracks worse on a gusty flight.
        assert!(rms(1) < rms(10) && rms(10) < rms(40), "{curve:?}");
        let fine = longest_within(&curve, rms(2)).unwrap();
        let coarse = longest_within(&curve, rms(30)).unwrap();
        assert!(fine >= 2 && coarse >= 30 && coarse > fine, "{fine} {coarse}");
    }
}
