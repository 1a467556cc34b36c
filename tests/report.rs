//! `selftrig report` and the histogram logs it reads: the .hlog files are
//! HdrHistogram interval logs that parse back with the hdrhistogram crate and
//! hold exactly the histograms summary.json summarises; the report prints one
//! comparison table and writes every plot as PNG and SVG.

use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

mod common;
use common::{ok, read_json, selftrig, wall_clock_turn};

const PLOTS: [&str; 5] = ["tracking", "attitude", "triggers", "intervals", "latency"];

fn base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    } as u32;
    let mut out = Vec::new();
    for chunk in s.trim().trim_end_matches('=').as_bytes().chunks(4) {
        let acc = chunk
            .iter()
            .enumerate()
            .fold(0u32, |a, (i, &c)| a | val(c) << (18 - 6 * i));
        out.extend_from_slice(&acc.to_be_bytes()[1..chunk.len()]);
    }
    out
}

/// Every tagged histogram of one interval log.
fn parse_hlog(path: &Path) -> BTreeMap<String, Histogram<u64>> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let text = String::from_utf8_lossy(&bytes);
    assert!(
        text.starts_with("#[Histogram log format version"),
        "{} does not open with the HdrHistogram log header: {:?}",
        path.display(),
        text.lines().next()
    );
    let mut de = Deserializer::new();
    let mut out = BTreeMap::new();
    for entry in IntervalLogIterator::new(&bytes) {
        if let LogEntry::Interval(h) = entry.unwrap_or_else(|e| panic!("{}: {e:?}", path.display())) {
            let tag = h.tag().expect("every interval is tagged").as_str().to_string();
            let raw = base64(h.encoded_histogram());
            let hist: Histogram<u64> = de
                .deserialize(&mut raw.as_slice())
                .unwrap_or_else(|e| panic!("{tag}: {e:?}"));
            out.insert(tag, hist);
        }
    }
    out
}

/// The hlogs of a run hold the histograms its summary reports, value for value.
fn check_hlogs_match_summary(dir: &Path) {
    let s = read_json(&dir.join("summary.json"));
    let mut hists = BTreeMap::new();
    for node in ["plant", "sampler", "controller"] {
        hists.extend(parse_hlog(&dir.join(format!("{node}.hlog"))));
    }
    let lat = s["latency_ns"].as_object().expect("latency_ns");
    assert_eq!(
        hists.keys().collect::<Vec<_>>(),
        lat.keys().collect::<Vec<_>>(),
        "{}: hlog tags vs summary keys",
        dir.display()
    );
    for (tag, h) in &hists {
        let p = &lat[tag];
        assert_eq!(h.len(), p["count"].as_u64().unwrap(), "{tag}: count");
        if !h.is_empty() {
            assert_eq!(h.value_at_quantile(0.5), p["p50"].as_u64().unwrap(), "{tag}: p50");
            assert_eq!(h.value_at_quantile(0.99), p["p99"].as_u64().unwrap(), "{tag}: p99");
            assert_eq!(h.max(), p["max"].as_u64().unwrap(), "{tag}: max");
        }
    }
}

fn check_plots(dir: &Path, with_latency: bool) {
    for name in PLOTS {
        if name == "latency" && !with_latency {
            assert!(
                !dir.join("latency.png").exists(),
                "latency plot without histograms in {}",
                dir.display()
            );
            continue;
        }
        let png = std::fs::read(dir.join(format!("{name}.png")))
            .unwrap_or_else(|e| panic!("{}/{name}.png: {e}", dir.display()));
        assert!(
            png.len() > 1000 && png.starts_with(b"\x89PNG"),
            "{}/{name}.png is not a PNG",
            dir.display()
        );
        let svg = std::fs::read_to_string(dir.join(format!("{name}.svg")))
            .unwrap_or_else(|e| panic!("{}/{name}.svg: {e}", dir.display()));
        assert!(
            svg.len() > 1000 && svg.contains("<svg"),
            "{}/{name}.svg is not an SVG",
            dir.display()
        );
    }
}

#[test]
fn hlogs_parse_back_with_the_summary_counts() {
    // A wall-clock graph: it takes its turn (and the sim-clock graph run
    // beside it in this binary waits for it too).
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().expect("tempdir");
    let wall = tmp.path().join("wall");
    ok(&selftrig(&[
        "run",
        "--clock",
        "wall",
        "--policy",
        "self-triggered",
        "--duration",
        "1",
        "--out",
        wall.to_str().unwrap(),
    ]));
    check_hlogs_match_summary(&wall);
    let sim = tmp.path().join("sim");
    ok(&selftrig(&[
        "run",
        "--clock",
        "sim",
        "--policy",
        "periodic",
        "--duration",
        "1",
        "--out",
        sim.to_str().unwrap(),
    ]));
    check_hlogs_match_summary(&sim);
}

#[test]
fn run_writes_report_and_report_compares_against_both_baselines() {
    // Sim-clock graphs are processes too: not beside a wall-clock one.
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("main");
    // The main job's three runs, in sim clock to keep the test short.
    let stdout = ok(&selftrig(&[
        "run",
        "--clock",
        "sim",
        "--duration",
        "2",
        "--out",
        root.to_str().unwrap(),
    ]));
    let report_txt = std::fs::read_to_string(root.join("report.txt")).expect("selftrig run writes report.txt");
    assert!(
        stdout.contains(report_txt.lines().next().unwrap()),
        "the run prints its report"
    );
    let labels: Vec<String> = std::fs::read_dir(&root)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("summary.json").is_file())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    assert!(
        labels.contains(&"self-triggered".to_string()) && labels.contains(&"periodic-1".to_string()),
        "{labels:?}"
    );
    for l in &labels {
        check_plots(&root.join(l).join("plots"), true);
    }

    // `selftrig report` on the parent directory: one table, both baselines.
    let text = ok(&selftrig(&["report", root.to_str().unwrap()]));
    for want in [
        "samples",
        "messages total",
        "CPU ms sampler+controller",
        "hop sampler -> controller",
        "perturbed",
        "savings vs periodic every tick",
        "savings vs periodic at the same average rate",
        "verdict",
    ] {
        assert!(text.contains(want), "report lacks {want:?}:\n{text}");
    }
    for l in &labels {
        assert!(
            text.lines().next().unwrap().contains(l.as_str()),
            "no column for {l}:\n{text}"
        );
    }

    // JSON: the self-triggered run has a comparison against each baseline.
    let json: Value = serde_json::from_str(&ok(&selftrig(&[
        "report",
        "--json",
        "--no-plots",
        root.to_str().unwrap(),
    ])))
    .expect("json");
    let comps = json["comparisons"].as_array().expect("comparisons");
    let kinds: Vec<&str> = comps.iter().map(|c| c["baseline_kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["periodic_every_tick", "periodic_equal_rate"], "{json}");
    let every_tick = &comps[0];
    assert_eq!(every_tick["baseline"], "periodic-1");
    assert!(
        every_tick["saved_pct"]["samples"].as_f64().unwrap() > 0.0,
        "{every_tick}"
    );
    // Each verdict follows from the figures printed beside it.
    for c in comps {
        let saved = c["saved_pct"]["samples"].as_f64().unwrap();
        let dp = c["error_change_pct"]["pos_rms_after_settle"].as_f64().unwrap();
        let da = c["error_change_pct"]["att_rms_after_settle"].as_f64().unwrap();
        let (worse, better) = (dp > 0.0 && da > 0.0, dp <= 0.0 && da <= 0.0);
        let want = if saved <= 0.0 && worse {
            "DOMINATED"
        } else if saved >= 0.0 && better {
            "dominates"
        } else if worse || better {
            "trade-off"
        } else {
            "mixed"
        };
        assert_eq!(c["verdict"], want, "{c}");
    }

    // One run directory, plots elsewhere.
    let plots = tmp.path().join("plots");
    ok(&selftrig(&[
        "report",
        root.join("self-triggered").to_str().unwrap(),
        "--out",
        plots.to_str().unwrap(),
    ]));
    check_plots(&plots, true);
}

#[test]
fn report_of_an_in_process_run_shows_dashes_and_skips_latency() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("inproc");
    ok(&selftrig(&["sim", "--duration", "2", "--out", dir.to_str().unwrap()]));
    let text = ok(&selftrig(&["report", dir.to_str().unwrap()]));
    let cpu = text
        .lines()
        .find(|l| l.starts_with("CPU ms sampler+controller"))
        .expect("cpu row");
    assert!(cpu.trim_end().ends_with('-'), "{cpu}");
    assert!(
        text.contains("no periodic every tick (2 ms) baseline"),
        "missing baseline not reported:\n{text}"
    );
    check_plots(&dir.join("plots"), false);
}

#[test]
fn report_of_a_directory_without_runs_is_a_usage_error() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = selftrig(&["report", tmp.path().to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
}

/// A summary.json written by a build with another layout is refused with
/// one line naming the file and both schema numbers, exit 2.
#[test]
fn a_summary_of_another_schema_is_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    write_summary(
        tmp.path(),
        "periodic",
        1,
        10000,
        (1500, 1500, 0.001, 0.001),
        (7000, 7000, 0.001, 0.001),
    );
    let path = tmp.path().join("periodic-1").join("summary.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["schema"] = 1.into();
    std::fs::write(&path, v.to_string()).unwrap();
    let out = selftrig(&["report", tmp.path().to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("summary.json") && err.contains("schema 1"), "{err}");
    assert!(
        err.contains(&format!("schema {}", selftrig_runtime::summary::SUMMARY_SCHEMA)),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// A summary.json with hand-set counts and errors: (samples, ticks, pos rms,
/// att rms) for the steady [3, 6) s and perturbed [6, 20] s windows.
fn write_summary(
    dir: &Path,
    kind: &str,
    interval: u64,
    samples: u64,
    steady: (u64, u64, f64, f64),
    perturbed: (u64, u64, f64, f64),
) {
    let label = if kind == "periodic" {
        format!("periodic-{interval}")
    } else {
        kind.to_string()
    };
    let w = |(n, t, p, a): (u64, u64, f64, f64)| serde_json::json!({ "samples": n, "ticks": t, "pos_rms_m": p, "pos_max_m": 2.0 * p, "att_rms_rad": a, "att_max_rad": 2.0 * a });
    let s = serde_json::json!({
        "schema": selftrig_runtime::summary::SUMMARY_SCHEMA,
        "scenario": "paper-helix",
        "policy": { "kind": kind, "reference": "cl", "lambda": null, "m_max": 10, "rule": "first", "interval_ticks": interval },
        "label": label,
        "actuation": "horizon",
        "clock": "inproc",
        "duration_s": 20.0,
        "samples": samples,
        "mean_interval_ms": 20e3 / samples as f64,
        "min_interval_ticks": 1,
        "max_interval_ticks": 10,
        "bounded": true,
        "all": w((samples, 10000, 0.05, 0.05)),
        "steady": w(steady),
        "perturbed": w(perturbed),
    });
    let d = dir.join(&label);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("summary.json"), serde_json::to_string_pretty(&s).unwrap()).unwrap();
}

/// A hand-computed case. The triggered run has 1600 samples in all, so
/// `duration / samples` would point at periodic-6; after the settle time,
/// where errors are scored, it has 150 + 1100 = 1250 samples in 8500 ticks:
/// 6.8, so periodic-7. Against periodic-7 (214 + 1000 = 1214 samples after
/// settle; pos RMS 3.22 vs 3.73 mm, att RMS 10.0 vs 10.9 mrad) it is
/// DOMINATED; against periodic-6 (which tracks better with more samples) it
/// would be a trade-off, and against periodic-1 it is one.
#[test]
fn verdicts_of_a_hand_computed_case() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path();
    write_summary(
        root,
        "self-triggered",
        1,
        1600,
        (150, 1500, 2e-3, 2e-3),
        (1100, 7000, 4e-3, 12e-3),
    );
    write_summary(
        root,
        "periodic",
        1,
        10000,
        (1500, 1500, 2.2e-3, 2e-3),
        (7000, 7000, 1.5e-3, 3e-3),
    );
    write_summary(
        root,
        "periodic",
        6,
        1667,
        (250, 1500, 2.2e-3, 2e-3),
        (1167, 7000, 3.0e-3, 9e-3),
    );
    write_summary(
        root,
        "periodic",
        7,
        1429,
        (214, 1500, 2.2e-3, 2e-3),
        (1000, 7000, 3.4e-3, 11e-3),
    );
    let json: Value = serde_json::from_str(&ok(&selftrig(&[
        "report",
        "--json",
        "--no-plots",
        root.to_str().unwrap(),
    ])))
    .expect("json");
    let comps = json["comparisons"].as_array().expect("comparisons");
    assert_eq!(comps.len(), 2, "{json}");
    let (every, equal) = (&comps[0], &comps[1]);
    assert_eq!(every["baseline"], "periodic-1", "{every}");
    assert_eq!(every["verdict"], "trade-off", "{every}");
    assert_eq!(equal["baseline_kind"], "periodic_equal_rate");
    assert_eq!(equal["want_interval_ticks"], 7, "{equal}");
    assert_eq!(equal["baseline"], "periodic-7", "{equal}");
    assert_eq!(equal["verdict"], "DOMINATED", "{equal}");
    // Samples saved after settle: (1214 - 1250) / 1214.
    let saved = equal["saved_pct"]["samples"].as_f64().unwrap();
    assert!((saved - 100.0 * (1214.0 - 1250.0) / 1214.0).abs() < 1e-9, "{equal}");
    // After-settle RMS, tick-weighted: sqrt((1500 * 2^2 + 7000 * 4^2) / 8500) mm.
    let pos = |p_s: f64, p_p: f64| ((1500.0 * p_s * p_s + 7000.0 * p_p * p_p) / 8500.0).sqrt();
    let change = equal["error_change_pct"]["pos_rms_after_settle"].as_f64().unwrap();
    assert!(
        (change - 100.0 * (pos(2.0, 4.0) / pos(2.2, 3.4) - 1.0)).abs() < 1e-9,
        "{equal}"
    );
}
