//! One flight through the link (a row of `bench link`), and its verdict.

use selftrig_runtime::link::LinkRate;
use selftrig_runtime::summary::GraphSummary;
use serde::Serialize;

/// Failsafe time a flight may spend and still fly: 0.1 s is 50 ticks, five
/// times the 20 ms grace, so a link that stalls once for a few ticks passes
/// and one that keeps the vehicle on its failsafe does not.
pub const MAX_FAILSAFE_S: f64 = 0.1;

/// How much worse than the same policy on the unlimited link its perturbed
/// position RMS may be and still fly: the link may cost tracking, not double it.
pub const MAX_RMS_VS_UNLIMITED: f64 = 2.0;

/// One policy at one rate (and seed).
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub rate: String,
    pub rate_bps: Option<u64>,
    pub policy: String,
    /// The gust seed of `--min-rate` flights, the loops seed of
    /// `--vehicles` ones (`None`: the scenario as it is).
    pub seed: Option<u64>,
    /// Vehicles through the link (loops of the graph; 1 but for `--vehicles`).
    pub vehicles: usize,
    /// `graph.late_commands` of the flight.
    pub late_commands: String,
    /// Why the run failed, if it did (the other fields are then empty).
    pub error: Option<String>,
    pub samples: u64,
    pub bytes_to_ground: u64,
    pub bytes_to_vehicle: u64,
    /// Share of the link's rate each direction used over the flight.
    pub util_to_ground: Option<f64>,
    pub util_to_vehicle: Option<f64>,
    /// Packets the token buckets (or the veth) dropped.
    pub drops: u64,
    /// Sequence gaps the receivers saw (samples at the controller, commands at the plant).
    pub seq_gaps: u64,
    /// Commands the plant refused as late, samples the controller refused as old.
    pub stale_commands: u64,
    pub stale_samples: u64,
    /// Bridge send to bridge receive, each direction (queueing and transmit), us.
    pub to_ground_p50_us: f64,
    pub to_ground_p99_us: f64,
    pub to_vehicle_p50_us: f64,
    pub to_vehicle_p99_us: f64,
    pub e2e_p50_us: f64,
    pub e2e_p99_us: f64,
    pub perturbed_pos_rms_mm: f64,
    pub perturbed_pos_max_mm: f64,
    pub failsafe_s: f64,
    pub bounded: bool,
    /// Flies or fails, and why: see [`Verdict`].
    pub verdict: Verdict,
}

/// Whether a flight flies: failsafe under [`MAX_FAILSAFE_S`] and perturbed
/// position RMS within [`MAX_RMS_VS_UNLIMITED`] times the same policy's on
/// the unlimited link. Staying bounded is not enough.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "verdict", content = "why", rename_all = "kebab-case")]
pub enum Verdict {
    Flies,
    Fails(String),
    /// Not judged yet (its unlimited reference is still to fly).
    Pending,
}

impl Verdict {
    pub fn flies(&self) -> bool {
        *self == Verdict::Flies
    }

    /// The verdict of `row` against `reference`, the same policy's flight on
    /// the unlimited link (`None` when that did not fly: nothing to compare).
    pub fn judge(row: &Row, reference: Option<&Row>) -> Verdict {
        if let Some(e) = &row.error {
            return Verdict::Fails(format!("run failed: {e}"));
        }
        let reference = reference.filter(|r| r.error.is_none()).map(|r| r.perturbed_pos_rms_mm);
        Verdict::of(row.failsafe_s, row.perturbed_pos_rms_mm, reference)
    }

    /// The verdict of one vehicle's figures: its failsafe time, its
    /// perturbed position RMS and, if it flew, the same vehicle's RMS on the
    /// unlimited link (mm).
    pub fn of(failsafe_s: f64, rms_mm: f64, unlimited_rms_mm: Option<f64>) -> Verdict {
        if failsafe_s >= MAX_FAILSAFE_S {
            return Verdict::Fails(format!("failsafe {failsafe_s:.2} s"));
        }
        let Some(reference) = unlimited_rms_mm else {
            return Verdict::Fails("no unlimited-link flight to compare with".into());
        };
        if rms_mm > MAX_RMS_VS_UNLIMITED * reference {
            return Verdict::Fails(format!(
                "RMS {rms_mm:.2} mm > {MAX_RMS_VS_UNLIMITED}x unlimited's {reference:.2} mm"
            ));
        }
        Verdict::Flies
    }

    /// The table's cell.
    pub fn cell(&self) -> String {
        match self {
            Verdict::Flies => "flies".into(),
            Verdict::Fails(why) => format!("fails: {why}"),
            Verdict::Pending => "-".into(),
        }
    }
}

/// What a flight is: its rate, policy label, seed and late-command rule.
#[derive(Debug, Clone)]
pub struct Flight {
    pub rate: LinkRate,
    pub policy: String,
    pub seed: Option<u64>,
    pub vehicles: usize,
    pub late_commands: &'static str,
}

impl Row {
    pub fn of(f: &Flight, s: &GraphSummary) -> Row {
        let link = s.facts.link.as_ref();
        let hop = |name: &str| s.facts.latency_ns.get(name).copied().unwrap_or_default();
        let (e2e, up, down) = (hop("e2e"), hop("network_sample"), hop("network_command"));
        let duration_s = s.core.duration_s.max(f64::MIN_POSITIVE);
        let util = |bytes: u64| f.rate.bps().map(|bps| bytes as f64 * 8.0 / duration_s / bps as f64);
        let integrity = &s.facts.integrity;
        let (bytes_to_ground, bytes_to_vehicle) = link.map_or((0, 0), |l| (l.bytes.to_ground, l.bytes.to_vehicle));
        Row {
            error: None,
            samples: s.core.samples,
            bytes_to_ground,
            bytes_to_vehicle,
            util_to_ground: util(bytes_to_ground),
            util_to_vehicle: util(bytes_to_vehicle),
            drops: link.map_or(0, |l| l.drops),
            seq_gaps: integrity.sample.map_or(0, |i| i.gaps) + integrity.command.map_or(0, |i| i.gaps),
            stale_commands: integrity.command.map_or(0, |i| i.stale),
            stale_samples: integrity.sample.map_or(0, |i| i.stale),
            to_ground_p50_us: up.p50 as f64 * 1e-3,
            to_ground_p99_us: up.p99 as f64 * 1e-3,
            to_vehicle_p50_us: down.p50 as f64 * 1e-3,
            to_vehicle_p99_us: down.p99 as f64 * 1e-3,
            e2e_p50_us: e2e.p50 as f64 * 1e-3,
            e2e_p99_us: e2e.p99 as f64 * 1e-3,
            perturbed_pos_rms_mm: s.core.perturbed.pos_rms_m * 1e3,
            perturbed_pos_max_mm: s.core.perturbed.pos_max_m * 1e3,
            // The summary's sum of spans can come out as -0.00 for none.
            failsafe_s: s.facts.failsafe.total_s.max(0.0),
            bounded: s.core.bounded,
            verdict: Verdict::Pending,
            ..Row::empty(f)
        }
    }

    pub fn failed(f: &Flight, error: String) -> Row {
        Row {
            error: Some(error),
            ..Row::empty(f)
        }
    }

    fn empty(f: &Flight) -> Row {
        Row {
            rate: f.rate.to_string(),
            rate_bps: f.rate.bps(),
            policy: f.policy.clone(),
            seed: f.seed,
            vehicles: f.vehicles,
            late_commands: f.late_commands.to_string(),
            error: None,
            samples: 0,
            bytes_to_ground: 0,
            bytes_to_vehicle: 0,
            util_to_ground: None,
            util_to_vehicle: None,
            drops: 0,
            seq_gaps: 0,
            stale_commands: 0,
            stale_samples: 0,
            to_ground_p50_us: 0.0,
            to_ground_p99_us: 0.0,
            to_vehicle_p50_us: 0.0,
            to_vehicle_p99_us: 0.0,
            e2e_p50_us: 0.0,
            e2e_p99_us: 0.0,
            perturbed_pos_rms_mm: 0.0,
            perturbed_pos_max_mm: 0.0,
            failsafe_s: 0.0,
            bounded: false,
            verdict: Verdict::Fails("run failed".into()),
        }
    }
}

pub const CSV_HEADER: &str = "rate,rate_bps,policy,seed,vehicles,late_commands,error,samples,bytes_to_ground,bytes_to_vehicle,util_to_ground,util_to_vehicle,drops,seq_gaps,stale_commands,stale_samples,to_ground_p50_us,to_ground_p99_us,to_vehicle_p50_us,to_vehicle_p99_us,e2e_p50_us,e2e_p99_us,perturbed_pos_rms_mm,perturbed_pos_max_mm,failsafe_s,bounded,verdict";

pub fn csv_line(r: &Row) -> String {
    let opt = |x: Option<f64>| x.map(|v| format!("{v:.4}")).unwrap_or_default();
    format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.4},{:.4},{:.3},{},{}",
        r.rate,
        r.rate_bps.map(|b| b.to_string()).unwrap_or_default(),
        r.policy,
        r.seed.map(|s| s.to_string()).unwrap_or_default(),
        r.vehicles,
        r.late_commands,
        r.error.as_deref().unwrap_or("").replace([',', '\n'], ";"),
        r.samples,
        r.bytes_to_ground,
        r.bytes_to_vehicle,
        opt(r.util_to_ground),
        opt(r.util_to_vehicle),
        r.drops,
        r.seq_gaps,
        r.stale_commands,
        r.stale_samples,
        r.to_ground_p50_us,
        r.to_ground_p99_us,
        r.to_vehicle_p50_us,
        r.to_vehicle_p99_us,
        r.e2e_p50_us,
        r.e2e_p99_us,
        r.perturbed_pos_rms_mm,
        r.perturbed_pos_max_mm,
        r.failsafe_s,
        r.bounded,
        r.verdict.cell().replace([',', '\n'], ";"),
    )
}

/// The markdown table of `rows`.
pub fn table(rows: &[Row], duration_s: f64) -> String {
    let mut t = String::from(
        "| rate | policy | samples | kB/s up / down | use up / down | drops / gaps | stale cmd / smp | hop up p50/p99 | hop down p50/p99 | e2e p99 | perturbed pos RMS | failsafe | verdict |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for r in rows {
        if let Some(e) = &r.error {
            t.push_str(&format!("| {} | {} | failed: {e} |\n", r.rate, r.policy));
            continue;
        }
        let kbs = |b: u64| b as f64 / duration_s / 1e3;
        let pct = |u: Option<f64>| u.map_or("-".to_string(), |u| format!("{:.0} %", u * 100.0));
        t.push_str(&format!(
            "| {} | {} | {} | {:.1} / {:.1} | {} / {} | {} / {} | {} / {} | {:.0} / {:.0} us | {:.0} / {:.0} us | {:.0} us | {:.2} mm | {:.2} s | {} |\n",
            r.rate,
            r.policy,
            r.samples,
            kbs(r.bytes_to_ground),
            kbs(r.bytes_to_vehicle),
            pct(r.util_to_ground),
            pct(r.util_to_vehicle),
            r.drops,
            r.seq_gaps,
            r.stale_commands,
            r.stale_samples,
            r.to_ground_p50_us,
            r.to_ground_p99_us,
            r.to_vehicle_p50_us,
            r.to_vehicle_p99_us,
            r.e2e_p99_us,
            r.perturbed_pos_rms_mm,
            r.failsafe_s,
            r.verdict.cell(),
        ));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flight() -> Flight {
        Flight {
            rate: LinkRate::Bps(500_000),
            policy: "periodic-1".into(),
            seed: None,
            vehicles: 1,
            late_commands: "refuse",
        }
    }

    fn flown(rms_mm: f64, failsafe_s: f64) -> Row {
        Row {
            error: None,
            perturbed_pos_rms_mm: rms_mm,
            failsafe_s,
            bounded: true,
            ..Row::empty(&flight())
        }
    }

    #[test]
    fn a_bounded_vehicle_on_its_failsafe_does_not_fly() {
        let reference = flown(3.7, 0.0);
        assert_eq!(Verdict::judge(&flown(3.9, 0.05), Some(&reference)), Verdict::Flies);
        let v = Verdict::judge(&flown(3.9, 10.8), Some(&reference));
        assert!(v.cell().contains("failsafe 10.80 s"), "{}", v.cell());
        assert!(!Verdict::judge(&flown(3.9, MAX_FAILSAFE_S), Some(&reference)).flies());
    }

    #[test]
    fn tracking_worse_than_twice_the_unlimited_links_fails() {
        let reference = flown(3.0, 0.0);
        assert!(Verdict::judge(&flown(6.0, 0.0), Some(&reference)).flies());
        let v = Verdict::judge(&flown(6.01, 0.0), Some(&reference));
        assert!(
            v.cell().contains("RMS 6.01 mm > 2x unlimited's 3.00 mm"),
            "{}",
            v.cell()
        );
    }

    #[test]
    fn a_failed_run_or_a_missing_reference_fails() {
        let broken = Row::failed(&flight(), "the ground timed out".into());
        assert!(Verdict::judge(&broken, None).cell().contains("the ground timed out"));
        assert!(!Verdict::judge(&flown(1.0, 0.0), None).flies());
        assert!(!Verdict::judge(&flown(1.0, 0.0), Some(&broken)).flies());
    }
}
