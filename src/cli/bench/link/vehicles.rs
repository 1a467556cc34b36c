//! `bench link --vehicles [RATE]`: how many vehicles fly through one link,
//! per policy. N vehicles are the N loops of one graph (`run --loops N
//! --link RATE`), each its own draw of the scenario's gusts and start
//! ([`LoopSpec::scenario_of`] from the loops seed), so they are not in
//! phase; one bridge per site carries all of them. N doubles from 1 until a
//! flight fails, then is bisected (a policy that flies N is taken to fly
//! fewer). N flies when every vehicle flies ([`Verdict::of`]) against the
//! same vehicle in the same N-vehicle graph on the unlimited link: the same
//! CPU load, only the link's rate differs. Each policy's count is printed
//! beside that of the best periodic policy at equal error: the periodic of
//! the set with the most vehicles whose one vehicle's unlimited-link RMS is
//! no worse than the policy's. Unless `--no-equal-error`, the set holds
//! periodic at each policy's equal error ([`super::equal_error`]): the
//! periodic policies a user names may all track far better than the policy.

use super::row::{Row, Verdict};
use super::{Bench, Flown};
use crate::cli::common::CliError;
use crate::cli::policy_choice::PolicyChoice;
use selftrig_runtime::link::LinkRate;
use selftrig_runtime::loops::LoopSpec;
use selftrig_runtime::scenario::PolicyKind;
use selftrig_runtime::summary::GraphSummary;
use serde::Serialize;

/// Most vehicles `--max-vehicles` may ask for: a graph's loops beyond what
/// two cores serve at 500 Hz through two bridges.
pub const MAX_VEHICLES: usize = 64;

/// Loops seed when `--loops-seed` is not given: vehicles out of phase.
const DEFAULT_SEED: u64 = 1;

/// One policy's count.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleCount {
    pub policy: String,
    pub periodic: bool,
    /// Its one vehicle's perturbed position RMS on the unlimited link, mm:
    /// the error it is compared at.
    pub unlimited_rms_mm: f64,
    /// The most vehicles that flew (0: not even one).
    pub vehicles: usize,
    /// Each N flown, in order, and its verdict.
    pub tried: Vec<(usize, Verdict)>,
    /// Bytes per second on the link at `vehicles`, each way.
    pub bytes_per_s_to_ground: Option<f64>,
    pub bytes_per_s_to_vehicle: Option<f64>,
    /// The best periodic policy at equal error, its count, and this
    /// policy's count as a ratio to it.
    pub baseline: Option<String>,
    pub baseline_vehicles: Option<usize>,
    pub ratio_to_baseline: Option<f64>,
}

/// Each vehicle's (failsafe s, perturbed position RMS mm) in a flight.
fn per_vehicle(s: &GraphSummary) -> Vec<(f64, f64)> {
    if s.facts.loops.is_empty() {
        return vec![(s.facts.failsafe.total_s.max(0.0), s.core.perturbed.pos_rms_m * 1e3)];
    }
    s.facts
        .loops
        .iter()
        .map(|l| (l.failsafe_s.max(0.0), l.perturbed_pos_rms_m * 1e3))
        .collect()
}

/// Whether every vehicle of `limited` flies against the same vehicle of
/// `unlimited` (the first that does not, and why).
pub fn judge(limited: &Flown, unlimited: &Flown) -> Verdict {
    let Some(l) = &limited.summary else {
        return Verdict::judge(&limited.row, None);
    };
    let Some(u) = &unlimited.summary else {
        return Verdict::Fails(format!(
            "the unlimited link's flight failed: {}",
            unlimited.row.error.as_deref().unwrap_or("?")
        ));
    };
    judge_vehicles(&per_vehicle(l), &per_vehicle(u))
}

fn judge_vehicles(limited: &[(f64, f64)], unlimited: &[(f64, f64)]) -> Verdict {
    if limited.len() != unlimited.len() {
        return Verdict::Fails(format!(
            "{} vehicles reported, {} on the unlimited link",
            limited.len(),
            unlimited.len()
        ));
    }
    for (i, (&(failsafe, rms), &(u_failsafe, u_rms))) in limited.iter().zip(unlimited).enumerate() {
        // A vehicle that does not fly on the unlimited link has nothing to
        // be compared with: the machine, not the link, is the limit.
        let reference = (u_failsafe < super::row::MAX_FAILSAFE_S).then_some(u_rms);
        if let Verdict::Fails(why) = Verdict::of(failsafe, rms, reference) {
            return Verdict::Fails(format!("vehicle {i}: {why}"));
        }
    }
    Verdict::Flies
}

/// The most `n` in `1..=max` for which `flies(n)`, assuming that a count
/// that flies means every smaller one does: doubling from 1, then bisecting
/// between the last that flew and the first that did not. 0 if 1 fails.
pub fn most<E>(max: usize, mut flies: impl FnMut(usize) -> Result<bool, E>) -> Result<usize, E> {
    let (mut lo, mut hi) = (0, None);
    let mut n = 1;
    while hi.is_none() && lo < max {
        if flies(n)? {
            lo = n;
            n = (n * 2).min(max);
        } else {
            hi = Some(n);
        }
    }
    let Some(mut hi) = hi else { return Ok(lo) };
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if flies(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(lo)
}

/// The best periodic at equal error for each non-periodic policy.
pub fn attach_baselines(counts: &mut [VehicleCount]) {
    let periodic: Vec<VehicleCount> = counts.iter().filter(|c| c.periodic).cloned().collect();
    for c in counts.iter_mut().filter(|c| !c.periodic) {
        let best = periodic
            .iter()
            .filter(|q| q.unlimited_rms_mm <= c.unlimited_rms_mm)
            .max_by_key(|q| q.vehicles);
        if let Some(q) = best {
            c.baseline = Some(q.policy.clone());
            c.baseline_vehicles = Some(q.vehicles);
            c.ratio_to_baseline = (q.vehicles > 0).then(|| c.vehicles as f64 / q.vehicles as f64);
        }
    }
}

/// The baseline's cell: its label, or, when no periodic tracks as well as
/// the policy (it beats periodic sampling every tick), the most accurate
/// periodic and its count, which it then dominates or not: no ratio, since
/// no periodic interval is at its error.
fn baseline_cell(c: &VehicleCount, counts: &[VehicleCount]) -> String {
    if c.periodic {
        return "-".into();
    }
    if let Some(b) = &c.baseline {
        return b.clone();
    }
    match counts
        .iter()
        .filter(|q| q.periodic)
        .min_by(|a, b| a.unlimited_rms_mm.total_cmp(&b.unlimited_rms_mm))
    {
        Some(q) => format!(
            "none meets its error (the most accurate, {} at {:.3} mm, flies {})",
            q.policy, q.unlimited_rms_mm, q.vehicles
        ),
        None => "none meets its error".into(),
    }
}

pub fn table(counts: &[VehicleCount], rate: LinkRate) -> String {
    let mut t = format!(
        "| policy | 1 vehicle's unlimited RMS | vehicles that fly at {rate} | kB/s up / down there | flights (N: verdict) | best periodic at equal error | its vehicles | ratio |\n|---|---:|---:|---:|---|---|---:|---:|\n"
    );
    for c in counts {
        let tried: Vec<String> = c.tried.iter().map(|(n, v)| format!("{n}: {}", v.cell())).collect();
        let kbs = match (c.bytes_per_s_to_ground, c.bytes_per_s_to_vehicle) {
            (Some(g), Some(v)) => format!("{:.1} / {:.1}", g / 1e3, v / 1e3),
            _ => "-".into(),
        };
        t.push_str(&format!(
            "| {} | {:.2} mm | {} | {} | {} | {} | {} | {} |\n",
            c.policy,
            c.unlimited_rms_mm,
            c.vehicles,
            kbs,
            tried.join("; "),
            baseline_cell(c, counts),
            c.baseline_vehicles.map_or("-".into(), |v| v.to_string()),
            c.ratio_to_baseline.map_or("-".into(), |r| format!("{r:.2}")),
        ));
    }
    t
}

/// One policy's ramp: every flight's rows, its count, and its one-vehicle
/// unlimited flight (the equal-rate periodic is derived from the
/// self-trigger's).
fn ramp(
    bench: &Bench,
    rate: LinkRate,
    choice: &PolicyChoice,
    seed: u64,
    rows: &mut Vec<Row>,
) -> Result<(VehicleCount, Option<(Row, GraphSummary)>), CliError> {
    let mut tried = Vec::new();
    let mut single = None;
    let first_row = rows.len();
    let vehicles = most(bench.a.max_vehicles, |n| -> Result<bool, CliError> {
        let loops = LoopSpec::new(n as u64, Some(seed)).map_err(|e| CliError::Usage(e.to_string()))?;
        let unlimited = bench.fly_loops(LinkRate::Unlimited, choice, None, loops)?;
        let mut limited = bench.fly_loops(rate, choice, None, loops)?;
        let verdict = judge(&limited, &unlimited);
        limited.row.verdict = verdict.clone();
        let mut u = unlimited.row.clone();
        u.verdict = judge(&unlimited, &unlimited);
        if n == 1 {
            single = Some((u.clone(), unlimited.summary.clone()));
        }
        if !bench.a.json {
            println!("  {} x{n} at {rate}: {}", limited.row.policy, verdict.cell());
        }
        let flies = verdict.flies();
        rows.push(u);
        rows.push(limited.row);
        tried.push((n, verdict));
        Ok(flies)
    })?;
    let (one, summary) = single.expect("the ramp flies one vehicle first");
    let duration_s = bench.scenario.duration_s;
    let per_s = |b: u64| b as f64 / duration_s;
    // The limited-link flight of the count that flew (none for 0).
    let best = rows[first_row..]
        .iter()
        .find(|r| r.rate_bps.is_some() && r.vehicles == vehicles && r.verdict.flies());
    Ok((
        VehicleCount {
            policy: one.policy.clone(),
            periodic: choice.kind == PolicyKind::Periodic,
            unlimited_rms_mm: one.perturbed_pos_rms_mm,
            vehicles,
            tried,
            bytes_per_s_to_ground: best.map(|r| per_s(r.bytes_to_ground)),
            bytes_per_s_to_vehicle: best.map(|r| per_s(r.bytes_to_vehicle)),
            baseline: None,
            baseline_vehicles: None,
            ratio_to_baseline: None,
        },
        summary.map(|s| (one, s)),
    ))
}

/// Every policy's count at `rate`; prints the table and writes
/// DIR/vehicles.json. Returns every flight's row.
pub fn run(bench: &Bench, rate: LinkRate) -> Result<Vec<Row>, CliError> {
    let a = bench.a;
    let seed = a.closed_loop.loops.loops_seed.unwrap_or(DEFAULT_SEED);
    if !a.json {
        println!(
            "vehicles through one {rate} link (loops seed {seed}, up to {}; each N also on the unlimited link):",
            a.max_vehicles
        );
    }
    let mut rows = Vec::new();
    let mut choices = a.policies.clone();
    let mut counts = Vec::new();
    let mut i = 0;
    while i < choices.len() {
        let (count, single) = ramp(bench, rate, &choices[i], seed, &mut rows)?;
        // Baselines derived from this policy's one vehicle join right after it.
        let mut derived = Vec::new();
        if choices[i].kind == PolicyKind::SelfTriggered {
            derived.extend(single.as_ref().and_then(|(_, s)| bench.equal_rate_choice(&choices, s)));
        }
        if let Some((one, _)) = &single {
            // (the scenario its one vehicle flew: loop 0 of the loops seed)
            let scenario = bench.scenario_of(Some(seed))?;
            let known: Vec<PolicyChoice> = choices.iter().chain(&derived).cloned().collect();
            derived.extend(bench.equal_error_choice(&known, &choices[i], &scenario, one)?);
        }
        for (j, c) in derived.into_iter().enumerate() {
            choices.insert(i + 1 + j, c);
        }
        counts.push(count);
        i += 1;
    }
    attach_baselines(&mut counts);
    selftrig_runtime::rundir::write_json(&bench.root.join("vehicles.json"), &counts)
        .map_err(CliError::io("writing vehicles.json"))?;
    if !a.json {
        print!("{}", table(&counts, rate));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ramp_finds_the_most_that_fly() {
        for threshold in [0usize, 1, 2, 3, 5, 8, 13, 24] {
            let mut flown = Vec::new();
            let got = most(24, |n| {
                flown.push(n);
                Ok::<_, ()>(n <= threshold)
            })
            .unwrap();
            assert_eq!(got, threshold, "flew {flown:?}");
            assert!(flown.len() <= 10, "{threshold}: {flown:?}");
        }
        // Never past the most asked for.
        let mut flown = Vec::new();
        assert_eq!(
            most(5, |n| {
                flown.push(n);
                Ok::<_, ()>(true)
            }),
            Ok(5)
        );
        assert_eq!(flown, [1, 2, 4, 5]);
    }

    #[test]
    fn every_vehicle_must_fly_against_itself_on_the_unlimited_link() {
        let unlimited = [(0.0, 1.0), (0.0, 4.0)];
        assert!(judge_vehicles(&[(0.0, 1.9), (0.05, 7.9)], &unlimited).flies());
        let v = judge_vehicles(&[(0.0, 1.9), (0.0, 8.1)], &unlimited);
        assert!(v.cell().contains("vehicle 1: RMS 8.10 mm"), "{}", v.cell());
        let v = judge_vehicles(&[(0.2, 1.0), (0.0, 1.0)], &unlimited);
        assert!(v.cell().contains("vehicle 0: failsafe 0.20 s"), "{}", v.cell());
        // The unlimited link's own failure is no reference.
        let v = judge_vehicles(&[(0.0, 1.0), (0.0, 1.0)], &[(0.0, 1.0), (0.3, 1.0)]);
        assert!(v.cell().contains("vehicle 1: no unlimited-link flight"), "{}", v.cell());
        assert!(!judge_vehicles(&[(0.0, 1.0)], &unlimited).flies());
    }

    fn count(policy: &str, periodic: bool, rms: f64, vehicles: usize) -> VehicleCount {
        VehicleCount {
            policy: policy.into(),
            periodic,
            unlimited_rms_mm: rms,
            vehicles,
            tried: vec![],
            bytes_per_s_to_ground: None,
            bytes_per_s_to_vehicle: None,
            baseline: None,
            baseline_vehicles: None,
            ratio_to_baseline: None,
        }
    }

    #[test]
    fn the_baseline_is_the_periodic_with_most_vehicles_at_equal_error() {
        let mut c = vec![
            count("periodic-1", true, 1.0, 1),
            count("periodic-4-h10", true, 2.0, 3),
            count("periodic-8", true, 6.0, 8),
            count("self-triggered", false, 2.5, 6),
            count("adaptive", false, 0.5, 4),
        ];
        attach_baselines(&mut c);
        assert_eq!(c[3].baseline.as_deref(), Some("periodic-4-h10"));
        assert_eq!(c[3].ratio_to_baseline, Some(2.0));
        assert_eq!(c[4].baseline, None);
        let t = table(&c, LinkRate::Bps(1_000_000));
        assert!(
            t.contains("none meets its error (the most accurate, periodic-1 at 1.000 mm, flies 1)"),
            "{t}"
        );
    }
}
