//! The JSON of `selftrig bench latency`: percentiles as it names them,
//! ratios, and the targets and the machine goal they are checked against.

use selftrig_runtime::ipc::WaitMode;
use selftrig_runtime::latency::Percentiles;
use serde_json::{json, Value};

/// Targets on graph hop / raw paced (issue: like with like, same invocation).
pub(super) const TARGET_P50: f64 = 1.3;
pub(super) const TARGET_P99_BLOCK: f64 = 1.5;
/// Goal on the graph's wake-up figures over the machine floor.
pub(super) const MACHINE_GOAL: f64 = 1.5;

/// The percentiles as the JSON output names them.
pub(super) fn pct_json(p: &Percentiles) -> Value {
    json!({
        "count": p.count,
        "p50_ns": p.p50,
        "p90_ns": p.p90,
        "p99_ns": p.p99,
        "p999_ns": p.p999,
        "max_ns": p.max,
        "mean_ns": p.mean,
    })
}

/// RTT/2 percentiles (each percentile of the round trip, halved).
pub(super) fn half(p: &Percentiles) -> Percentiles {
    Percentiles {
        count: p.count,
        p50: p.p50 / 2,
        p90: p.p90 / 2,
        p99: p.p99 / 2,
        p999: p.p999 / 2,
        max: p.max / 2,
        mean: p.mean / 2.0,
    }
}

fn ratio_f(a: u64, b: u64) -> Option<f64> {
    (b != 0).then(|| a as f64 / b as f64)
}

pub(super) fn ratio(a: u64, b: u64) -> Value {
    json!(ratio_f(a, b))
}

/// p50 and p99 ratios of `a` over `b`.
pub(super) fn ratios(a: &Percentiles, b: &Percentiles) -> Value {
    json!({ "p50": ratio(a.p50, b.p50), "p99": ratio(a.p99, b.p99) })
}

/// The targets on the primary figure: p50 <= 1.3 (both waits),
/// p99 <= 1.5 (block), graph hop over raw paced.
pub(super) fn targets(wait: WaitMode, hop: &Percentiles, raw_paced: &Percentiles) -> Value {
    let mut checks = vec![("p50", ratio_f(hop.p50, raw_paced.p50), TARGET_P50)];
    if wait == WaitMode::Block {
        checks.push(("p99", ratio_f(hop.p99, raw_paced.p99), TARGET_P99_BLOCK));
    }
    let missed: Vec<Value> = checks
        .iter()
        .filter(|(_, r, max)| !r.is_some_and(|r| r <= *max))
        .map(|(k, r, max)| json!({ "percentile": k, "ratio": r, "max": max }))
        .collect();
    let limits: serde_json::Map<String, Value> = checks.iter().map(|(k, _, max)| (k.to_string(), json!(max))).collect();
    json!({ "max_ratio": limits, "met": missed.is_empty(), "missed": missed })
}

/// The goal: sampler wake-up lateness and plant tick overrun within
/// 1.5x of the machine floor at p50 and p99.
pub(super) fn machine_goal(sampler: &Percentiles, plant: &Percentiles, floor: &Percentiles) -> Value {
    let checks = [
        ("sampler_wakeup_lateness p50", ratio_f(sampler.p50, floor.p50)),
        ("sampler_wakeup_lateness p99", ratio_f(sampler.p99, floor.p99)),
        ("plant_step_overrun p50", ratio_f(plant.p50, floor.p50)),
        ("plant_step_overrun p99", ratio_f(plant.p99, floor.p99)),
    ];
    let missed: Vec<Value> = checks
        .iter()
        .filter(|(_, r)| !r.is_some_and(|r| r <= MACHINE_GOAL))
        .map(|(k, r)| json!({ "what": k, "ratio": r }))
        .collect();
    json!({ "max_ratio": MACHINE_GOAL, "met": missed.is_empty(), "missed": missed })
}
