//! `selftrig soak` with real processes in real time: a 60 s soak under random
//! faults passes its health checks, and a violated check fails by name.

mod common;

use common::*;

#[test]
fn sixty_second_soak_with_random_faults_passes() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().to_str().unwrap();
    let out = selftrig(&[
        "soak",
        "--duration",
        "60",
        "--faults",
        "random",
        "--seed",
        "3",
        "--out",
        d,
    ]);
    ok(&out);
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(report.contains("result: PASS"), "{report}");
    let csv = std::fs::read_to_string(tmp.path().join("soak.csv")).unwrap();
    assert!(csv.lines().count() >= 10, "one row per 5 s check:\n{csv}");
    // The seeded schedule's faults, each detected once, each kill restarted once.
    let s = read_json(&tmp.path().join("summary.json"));
    let faults = s["faults"].as_array().expect("faults");
    assert!(faults.len() >= 3, "{faults:?}");
    for f in faults {
        let (at, by) = (f["injected_at_s"].as_f64().unwrap(), f["detected_at_s"].as_f64());
        assert!(by.is_some_and(|d| d >= at && d <= at + 1.0), "undetected: {f}");
    }
    assert_eq!(s["faults_undetected"].as_u64(), Some(0));
    for node in ["controller", "sampler"] {
        let kills = faults.iter().filter(|f| f["fault"] == format!("kill:{node}")).count() as u64;
        assert_eq!(
            s["restarts"][node].as_u64().unwrap_or(0),
            kills,
            "{node}: one restart per kill: {}",
            s["restart_log"]
        );
    }
    assert!(
        report.contains(&format!("faults detected {n}/{n}", n = faults.len())),
        "{report}"
    );
    assert_no_leftovers(tmp.path());
}

#[test]
fn soak_fails_naming_the_violated_check() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let out = failing_soak(tmp.path(), &[]);
    assert!(!out.status.success());
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        report.contains("result: FAIL") && report.contains("check `tracking` failed"),
        "{report}"
    );
    assert!(
        !tmp.path().join("summary.json").exists(),
        "a failed soak must not look complete"
    );
    assert_no_leftovers(tmp.path());
}
