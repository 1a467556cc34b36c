//! `selftrig sweep` on a tiny grid: the CSV has one row per setting plus the
//! periodic curve, the documented columns, consistent numbers, and the plots.

mod common;

use common::{ok, selftrig};

fn field<'a>(header: &[&str], row: &'a [&'a str], name: &str) -> &'a str {
    let i = header
        .iter()
        .position(|h| *h == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    row[i]
}

#[test]
fn tiny_sweep_writes_expected_rows_columns_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sw");
    let o = selftrig(&[
        "sweep",
        "--scenario",
        "gusty-hover",
        "--duration",
        "2",
        "--policies",
        "drift-rate,self-triggered,absolute-floor",
        "--m-max",
        "4",
        "--reference",
        "cl",
        "--tol-pos",
        "0.001,0.004",
        "--tol-att",
        "0.003",
        "--v-floor",
        "1e-6",
        "--jobs",
        "2",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("gusty-hover"), "{stdout}");
    assert!(stdout.contains("best:"), "{stdout}");
    let text = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "scenario",
        "policy",
        "setting",
        "m_max",
        "interval_ticks",
        "tol_pos_m",
        "tol_att_rad",
        "samples",
        "ticks",
        "sample_fraction",
        "bounded",
        "all_pos_rms_m",
        "steady_pos_max_m",
        "perturbed_pos_rms_m",
        "perturbed_att_max_rad",
        "rate_gusts_hz",
        "periodic_eq_pos_rms_m",
        "pos_rms_vs_periodic_pct",
        "dominated_by_periodic_ticks",
    ] {
        assert!(header.contains(&col), "missing {col} in {header:?}");
    }
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // self-triggered cl M4, absolute-floor cl M4, drift-rate 2 x 1, periodic 1..=4.
    assert_eq!(rows.len(), 1 + 1 + 2 + 4, "{text}");
    for r in &rows {
        assert_eq!(r.len(), header.len(), "{r:?}");
        assert_eq!(field(&header, r, "scenario"), "gusty-hover");
        assert_eq!(field(&header, r, "ticks"), "1000");
        assert_eq!(field(&header, r, "bounded"), "true", "{r:?}");
        let samples: f64 = field(&header, r, "samples").parse().unwrap();
        let frac: f64 = field(&header, r, "sample_fraction").parse().unwrap();
        assert!((frac - samples / 1000.0).abs() < 1e-12);
        let kind = field(&header, r, "policy");
        if kind == "periodic" {
            let n: f64 = field(&header, r, "interval_ticks").parse().unwrap();
            assert_eq!(samples, (1000.0 / n).ceil(), "{r:?}");
            assert_eq!(field(&header, r, "pos_rms_vs_periodic_pct"), "");
        } else {
            assert_eq!(field(&header, r, "m_max"), "4");
            assert!((250.0..=1000.0).contains(&samples), "{r:?}");
            // Compared against the periodic curve, which spans 1..=4 ticks.
            let eq: f64 = field(&header, r, "periodic_eq_pos_rms_m").parse().unwrap();
            assert!(eq > 0.0);
        }
    }
    let kinds: Vec<&str> = rows.iter().map(|r| field(&header, r, "policy")).collect();
    assert_eq!(kinds.iter().filter(|k| **k == "drift-rate").count(), 2);
    assert_eq!(kinds.iter().filter(|k| **k == "periodic").count(), 4);
    for ext in ["png", "svg"] {
        let p = out.join(format!("pareto-gusty-hover.{ext}"));
        let len = std::fs::metadata(&p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .len();
        assert!(len > 1000, "{} is {len} bytes", p.display());
    }
    // Deterministic: a second sweep on one thread writes the same CSV.
    let out2 = dir.path().join("sw2");
    let mut args: Vec<String> = Vec::new();
    args.extend(
        [
            "sweep",
            "-s",
            "gusty-hover",
            "--duration",
            "2",
            "--policies",
            "drift-rate,self-triggered,absolute-floor",
            "--m-max",
            "4",
            "--reference",
            "cl",
            "--tol-pos",
            "0.001,0.004",
            "--tol-att",
            "0.003",
            "--v-floor",
            "1e-6",
            "--jobs",
            "1",
            "--quiet",
            "--out",
        ]
        .map(String::from),
    );
    args.push(out2.to_str().unwrap().to_string());
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    ok(&selftrig(&refs));
    assert_eq!(std::fs::read_to_string(out2.join("sweep.csv")).unwrap(), text);
}

#[test]
fn sweep_rejects_bad_values() {
    let dir = tempfile::tempdir().unwrap();
    let o = selftrig(&[
        "sweep",
        "-s",
        "gusty-hover",
        "--duration",
        "1",
        "--tol-pos=-1",
        "--quiet",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("tol-pos"));
}
