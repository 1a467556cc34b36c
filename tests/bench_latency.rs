//! `selftrig bench latency` end to end, in its short mode: the real process
//! graph and the raw iceoryx2 ping-pong both run; only the output's shape and
//! sanity are checked, never a time.

use serde_json::Value;
use std::process::Command;
use std::sync::Mutex;

const EXE: &str = env!("CARGO_BIN_EXE_selftrig");

/// The benchmark pins processes and busy-polls: never two at once.
static SERIAL: Mutex<()> = Mutex::new(());

fn bench(extra: &[&str]) -> Value {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut args = vec!["bench", "latency", "--json", "--samples", "40"];
    args.extend_from_slice(extra);
    let out = Command::new(EXE).args(&args).output().expect("run selftrig");
    assert!(
        out.status.success(),
        "selftrig {args:?} failed ({}):\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON object ({e}):\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

fn assert_percentiles(c: &Value, key: &str) {
    let p = &c[key];
    for k in ["p50_ns", "p99_ns", "p999_ns", "max_ns"] {
        let v = p[k].as_u64().unwrap_or_else(|| panic!("{key}.{k} missing in {c}"));
        assert!(v > 0, "{key}.{k} is 0 in {c}");
    }
    let (p50, p99, p999, max) = (
        p["p50_ns"].as_u64(),
        p["p99_ns"].as_u64(),
        p["p999_ns"].as_u64(),
        p["max_ns"].as_u64(),
    );
    assert!(
        p50 <= p99 && p99 <= p999 && p999 <= max,
        "{key}: percentiles out of order in {c}"
    );
}

/// Every entry is either measured with all documented keys or skipped with a reason.
fn check_entry(c: &Value) {
    assert!(matches!(c["wait"].as_str(), Some("block" | "busy")), "bad wait in {c}");
    assert!(c["dma_latency_hold"].is_boolean(), "dma_latency_hold missing in {c}");
    if c["skipped"].as_bool() == Some(true) {
        assert!(
            !c["reason"].as_str().unwrap_or("").is_empty(),
            "skipped without a reason: {c}"
        );
        return;
    }
    for key in ["graph_hop", "graph_e2e", "raw", "raw_paced", "raw_rtt"] {
        assert_percentiles(c, key);
    }
    for hop in ["sampler_to_controller", "controller_to_plant", "controller_to_sampler"] {
        assert!(
            c["graph_hops"][hop]["p50_ns"].as_u64().unwrap_or(0) > 0,
            "hop {hop} missing in {c}"
        );
    }
    for key in ["ratio_p50", "ratio_p99"] {
        let r = c[key].as_f64().unwrap_or_else(|| panic!("{key} missing in {c}"));
        assert!(r.is_finite() && r > 0.0, "{key} = {r}");
    }
    // The ratio is the graph hop over raw, as documented.
    let expect = c["graph_hop"]["p50_ns"].as_f64().unwrap() / c["raw"]["p50_ns"].as_f64().unwrap();
    assert!((c["ratio_p50"].as_f64().unwrap() - expect).abs() < 1e-9 * expect.max(1.0));
}

#[test]
fn block_configurations_report_graph_and_raw_percentiles() {
    let v = bench(&["--wait", "block"]);
    let obj = v.as_object().expect("one object");
    assert_eq!(obj.keys().collect::<Vec<_>>(), ["configurations"]);
    let configs = v["configurations"].as_array().expect("configurations array");
    assert_eq!(configs.len(), 2, "block with and without the hold: {v}");
    for c in configs {
        assert_eq!(c["wait"], "block");
        check_entry(c);
    }
    // Without the hold the block configuration always runs.
    let plain = configs
        .iter()
        .find(|c| c["dma_latency_hold"] == false)
        .expect("block without hold");
    assert_eq!(plain["skipped"], false, "{plain}");
    assert_eq!(plain["graph_hop_name"], "sampler_to_controller");
    assert_eq!(plain["raw_lost"], 0, "{plain}");
}

#[test]
fn busy_configurations_are_measured_or_skipped_with_a_reason() {
    let v = bench(&["--wait", "busy"]);
    let configs = v["configurations"].as_array().expect("configurations array");
    assert_eq!(configs.len(), 2, "{v}");
    for c in configs {
        assert_eq!(c["wait"], "busy");
        check_entry(c);
    }
}
