//! `bench link --min-rate`: per policy and seed, the lowest link rate the
//! policy flies on, by bisection on a log scale; per policy its min and
//! median over seeds, and the median as a ratio to that of the best periodic
//! policy of the set at equal tracking error (the periodic whose
//! unlimited-link RMS is no worse than the policy's and whose median minimum
//! rate is the lowest). Unless `--no-equal-error`, the set holds periodic at
//! each policy's equal error ([`super::equal_error`]), found on the seed of
//! the policy's median unlimited-link RMS.

use super::row::{Row, Verdict};
use super::{Bench, Flown};
use crate::cli::common::CliError;
use crate::cli::policy_choice::PolicyChoice;
use selftrig_runtime::link::LinkRate;
use selftrig_runtime::scenario::PolicyKind;
use serde::Serialize;

/// The lowest rate in `[lo, hi]` (bit/s) at which `flies` holds, to within a
/// factor of `(hi/lo)^(1/2^steps)`, assuming a policy that flies at a rate
/// flies at every higher one. `Ok(None)`: it fails even at `hi`.
pub fn bisect<E>(
    lo: u64,
    hi: u64,
    steps: u32,
    mut flies: impl FnMut(u64) -> Result<bool, E>,
) -> Result<Option<u64>, E> {
    if !flies(hi)? {
        return Ok(None);
    }
    if flies(lo)? {
        return Ok(Some(lo));
    }
    let (mut lo, mut hi) = (lo, hi);
    for _ in 0..steps {
        if hi - lo <= 1000 {
            break;
        }
        // The geometric midpoint, rounded to whole kbit/s as tc takes it.
        let mid = (((lo as f64 * hi as f64).sqrt() / 1000.0).round() as u64 * 1000)
            .max(lo + 1)
            .min(hi - 1);
        if flies(mid)? {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Ok(Some(hi))
}

/// One policy's minimum rates over the seeds.
#[derive(Debug, Clone, Serialize)]
pub struct MinRate {
    pub policy: String,
    pub periodic: bool,
    /// Per seed: the lowest rate that flew (`None`: not even the top of the range).
    pub per_seed_bps: Vec<Option<u64>>,
    pub min_bps: Option<u64>,
    /// Median over seeds (a seed that never flew counts as above the range).
    pub median_bps: Option<u64>,
    /// Median perturbed position RMS on the unlimited link, mm.
    pub unlimited_rms_mm: f64,
    /// The best periodic policy at equal error, its median minimum rate, and
    /// this policy's median as a ratio to it.
    pub baseline: Option<String>,
    pub baseline_median_bps: Option<u64>,
    pub ratio_to_baseline: Option<f64>,
}

/// What `--min-rate` flew and found.
pub struct MinRateResult {
    pub rows: Vec<Row>,
    pub policies: Vec<MinRate>,
}

impl MinRateResult {
    /// Each policy's median minimum rate, for the plot.
    pub fn medians(&self) -> Vec<(String, u64)> {
        self.policies
            .iter()
            .filter_map(|p| p.median_bps.map(|m| (p.policy.clone(), m)))
            .collect()
    }
}

fn median_u64(v: &[Option<u64>]) -> Option<u64> {
    // A seed that never flew sorts above every rate.
    let mut s: Vec<u64> = v.iter().map(|x| x.unwrap_or(u64::MAX)).collect();
    s.sort_unstable();
    let m = s[s.len() / 2];
    (m != u64::MAX).then_some(m)
}

fn median_f64(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

/// The best periodic at equal error for each non-periodic policy.
pub fn attach_baselines(policies: &mut [MinRate]) {
    let periodic: Vec<MinRate> = policies.iter().filter(|p| p.periodic).cloned().collect();
    for p in policies.iter_mut().filter(|p| !p.periodic) {
        let best = periodic
            .iter()
            .filter(|q| q.unlimited_rms_mm <= p.unlimited_rms_mm)
            .min_by_key(|q| q.median_bps.unwrap_or(u64::MAX));
        if let Some(q) = best {
            p.baseline = Some(q.policy.clone());
            p.baseline_median_bps = q.median_bps;
            p.ratio_to_baseline = match (p.median_bps, q.median_bps) {
                (Some(a), Some(b)) => Some(a as f64 / b as f64),
                _ => None,
            };
        }
    }
}

fn kbit(b: Option<u64>) -> String {
    b.map_or("> range".to_string(), |b| format!("{} kbit/s", b / 1000))
}

pub fn table(policies: &[MinRate]) -> String {
    let mut t = String::from(
        "| policy | unlimited RMS (median) | lowest rate that flies, per seed | min | median | best periodic at equal error | its median | ratio |\n|---|---:|---|---:|---:|---|---:|---:|\n",
    );
    for p in policies {
        let seeds: Vec<String> = p.per_seed_bps.iter().map(|b| kbit(*b)).collect();
        t.push_str(&format!(
            "| {} | {:.2} mm | {} | {} | {} | {} | {} | {} |\n",
            p.policy,
            p.unlimited_rms_mm,
            seeds.join(", "),
            kbit(p.min_bps),
            kbit(p.median_bps),
            p.baseline
                .as_deref()
                .unwrap_or(if p.periodic { "-" } else { "none meets its error" }),
            if p.baseline.is_some() {
                kbit(p.baseline_median_bps)
            } else {
                "-".into()
            },
            p.ratio_to_baseline.map_or("-".into(), |r| format!("{r:.2}")),
        ));
    }
    t
}

pub fn run(bench: &Bench) -> Result<MinRateResult, CliError> {
    let a = bench.a;
    let [LinkRate::Bps(lo), LinkRate::Bps(hi)] = a.rate_range[..] else {
        unreachable!("checked in check_args")
    };
    let mut rows = Vec::new();
    let mut choices = a.policies.clone();
    let mut found: Vec<MinRate> = Vec::new();
    let mut i = 0;
    while i < choices.len() {
        let choice = choices[i];
        let (mut per_seed, mut rms) = (Vec::new(), Vec::new());
        let mut label = String::new();
        // Baselines derived from this policy's flights join right after it.
        let mut derived = Vec::new();
        let mut references = Vec::new();
        for seed in 0..a.seeds {
            let Flown {
                row: reference,
                summary,
            } = bench.fly(LinkRate::Unlimited, &choice, Some(seed))?;
            label = reference.policy.clone();
            if seed == 0 && choice.kind == PolicyKind::SelfTriggered {
                derived.extend(summary.as_ref().and_then(|s| bench.equal_rate_choice(&choices, s)));
            }
            let mut reference = reference;
            reference.verdict = Verdict::judge(&reference, Some(&reference.clone()));
            rms.push(reference.perturbed_pos_rms_mm);
            references.push((seed, reference.clone()));
            let usable = reference.verdict.flies();
            rows.push(reference.clone());
            if !usable {
                // Not even the unlimited link flies: no rate will.
                per_seed.push(None);
                continue;
            }
            let min = bisect(lo, hi, a.bisect_steps, |bps| -> Result<bool, CliError> {
                let mut row = bench.fly(LinkRate::Bps(bps), &choice, Some(seed))?.row;
                row.verdict = Verdict::judge(&row, Some(&reference));
                let flies = row.verdict.flies();
                rows.push(row);
                Ok(flies)
            })?;
            per_seed.push(min);
        }
        // Periodic at equal error, found on the seed of the median unlimited RMS.
        references.sort_by(|x, y| x.1.perturbed_pos_rms_mm.total_cmp(&y.1.perturbed_pos_rms_mm));
        if let Some((seed, median)) = references.get(references.len() / 2) {
            let known: Vec<PolicyChoice> = choices.iter().chain(&derived).copied().collect();
            let scenario = bench.scenario_of(Some(*seed))?;
            derived.extend(bench.equal_error_choice(&known, &choice, &scenario, median)?);
        }
        for (j, c) in derived.into_iter().enumerate() {
            choices.insert(i + 1 + j, c);
        }
        found.push(MinRate {
            policy: label,
            periodic: choice.kind == PolicyKind::Periodic,
            min_bps: per_seed.iter().flatten().min().copied(),
            median_bps: median_u64(&per_seed),
            per_seed_bps: per_seed,
            unlimited_rms_mm: median_f64(&rms),
            baseline: None,
            baseline_median_bps: None,
            ratio_to_baseline: None,
        });
        i += 1;
    }
    attach_baselines(&mut found);
    selftrig_runtime::rundir::write_json(&bench.root.join("min-rate.json"), &found)
        .map_err(CliError::io("writing min-rate.json"))?;
    if !a.json {
        println!(
            "lowest rate that flies ({} seeds, {}..{} kbit/s, {} bisection steps):",
            a.seeds,
            lo / 1000,
            hi / 1000,
            a.bisect_steps
        );
        print!("{}", table(&found));
    }
    Ok(MinRateResult { rows, policies: found })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bisection_finds_the_threshold_to_its_resolution() {
        for threshold in [40_000u64, 123_000, 500_000, 2_345_000, 7_900_000] {
            let mut flights = 0;
            let got = bisect(32_000, 8_000_000, 8, |bps| {
                flights += 1;
                Ok::<_, ()>(bps >= threshold)
            })
            .unwrap()
            .unwrap();
            // 8 halvings of a 250x range on a log scale: within 2.2 %, plus the kbit rounding.
            assert!(got >= threshold, "{threshold}: {got}");
            assert!((got as f64) <= threshold as f64 * 1.022 + 1000.0, "{threshold}: {got}");
            assert!(flights <= 10);
        }
    }

    #[test]
    fn bisection_reports_the_ends() {
        assert_eq!(bisect(32_000, 8_000_000, 5, |_| Ok::<_, ()>(true)), Ok(Some(32_000)));
        assert_eq!(bisect(32_000, 8_000_000, 5, |_| Ok::<_, ()>(false)), Ok(None));
    }

    fn rate(policy: &str, periodic: bool, rms: f64, median: Option<u64>) -> MinRate {
        MinRate {
            policy: policy.into(),
            periodic,
            per_seed_bps: vec![median],
            min_bps: median,
            median_bps: median,
            unlimited_rms_mm: rms,
            baseline: None,
            baseline_median_bps: None,
            ratio_to_baseline: None,
        }
    }

    #[test]
    fn the_baseline_is_the_cheapest_periodic_that_meets_the_error() {
        let mut p = vec![
            rate("periodic-1", true, 1.0, Some(900_000)),
            rate("periodic-4-h10", true, 2.0, Some(300_000)),
            rate("periodic-8-h10", true, 5.0, Some(100_000)),
            rate("self-triggered", false, 2.5, Some(150_000)),
            rate("adaptive", false, 0.5, Some(200_000)),
        ];
        attach_baselines(&mut p);
        // periodic-8 is cheaper but its error is worse than the trigger's.
        assert_eq!(p[3].baseline.as_deref(), Some("periodic-4-h10"));
        assert_eq!(p[3].ratio_to_baseline, Some(0.5));
        // No periodic of the set reaches 0.5 mm.
        assert_eq!(p[4].baseline, None);
        assert!(table(&p).contains("none meets its error"));
    }

    #[test]
    fn a_seed_that_never_flew_counts_above_the_range() {
        assert_eq!(median_u64(&[Some(1), None, None]), None);
        assert_eq!(median_u64(&[Some(3), Some(1), None]), Some(3));
    }
}
