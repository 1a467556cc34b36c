//! The two-site graph through a shaped link (`selftrig run --link RATE`):
//! vehicle and ground in two network namespaces, a Zenoh bridge per site.
//! Needs root and iproute2; without them each test says why it skips.
#![cfg(feature = "link")]

mod common;

use common::*;
use selftrig_runtime::link::netns::{interface_exists, netns_exists};
use serde_json::Value;
use std::path::Path;
use std::time::Duration;

fn tmpdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// The tests that need root and iproute2 (network namespaces and tc).
const NEEDS_NETNS: &[&str] = &[
    "self_triggered_sends_fewer_bytes_than_periodic_at_1mbit",
    "self_triggered_sends_fewer_bytes_than_periodic_unlimited",
    "sigterm_to_the_launcher_removes_the_link",
    "a_sigkilled_launchers_namespaces_are_found_removed_and_reported",
    "a_link_outage_is_covered_by_the_failsafe_and_the_run_completes",
    "a_killed_vehicle_bridge_is_restarted_and_the_run_completes",
    "a_killed_ground_bridge_is_restarted_and_the_run_completes",
    "four_loops_cross_one_link_each_on_its_own_keys_and_replay",
];

/// Return from test `$name` (saying so loudly) if this machine cannot link.
macro_rules! require_link {
    ($name:literal) => {
        debug_assert!(NEEDS_NETNS.contains(&$name), "{} missing from NEEDS_NETNS", $name);
        if skipped($name, cannot_netns()) {
            return;
        }
    };
}

#[test]
fn no_link_test_is_skipped() {
    let why = cannot_netns();
    let skipped: Vec<(&str, String)> = why
        .map(|why| NEEDS_NETNS.iter().map(|t| (*t, why.clone())).collect())
        .unwrap_or_default();
    no_test_is_skipped(&skipped);
}

/// [`link_launcher`] run to the end.
fn link_selftrig(args: &[&str]) -> std::process::Output {
    link_launcher(args).wait(DEFAULT_LIMIT)
}

/// Nothing of the run is left: no graph or bridge process, no iceoryx2
/// resource of either site, no namespace, no veth end.
fn assert_link_gone(dir: &Path) {
    assert_no_leftovers(dir);
    let link = read_json(&dir.join("link.json"));
    let run_id = link["run_id"].as_str().expect("run_id");
    for site in ["vehicle", "ground"] {
        let id = format!("{run_id}-{site}");
        let left = selftrig_runtime::ipc::run_resources(&id).expect("listing iceoryx2 resources");
        assert!(
            left.is_empty(),
            "{site} site's iceoryx2 resources left behind: {left:?}"
        );
        let pid = link["bridge_pids"][site].as_u64().expect("bridge pid") as u32;
        assert!(!pid_alive(pid), "the {site} bridge ({pid}) outlived the launcher");
    }
    // Restarted bridges' earlier generations too.
    assert_bridges_gone(&link);
    for key in ["vehicle", "ground"] {
        let ns = link["netns"][key].as_str().expect("netns name");
        assert!(!netns_exists(ns), "network namespace {ns} left behind");
    }
    for key in ["veth_vehicle", "veth_ground"] {
        let dev = link["netns"][key].as_str().expect("veth name");
        assert!(!interface_exists(dev), "veth {dev} left behind");
    }
}

fn link_run(dir: &Path, rate: &str, policy: &str) -> Value {
    let d = dir.to_str().unwrap();
    let out = link_selftrig(&[
        "run",
        "--out",
        d,
        "--no-probe",
        "--policy",
        policy,
        "--duration",
        "3",
        "--link",
        rate,
    ]);
    ok(&out);
    assert_link_gone(dir);
    assert_link_run_replays(dir);
    read_json(&dir.join("summary.json"))
}

/// A `--link` run was recorded on both sites and replays identical: the
/// controller on what crossed to it, the plant on what crossed back.
fn assert_link_run_replays(dir: &Path) {
    for f in ["sample", "command", "ground-sample", "ground-command", "plant"] {
        let p = dir.join("record").join(format!("{f}.iox2"));
        assert!(p.is_file(), "{} was not recorded", p.display());
    }
    let compared = assert_identical(dir);
    eprintln!("link run replayed: {compared}");
}

/// Bytes on the wire, both directions; checks on the way that the link
/// carried the run.
fn wire_bytes(s: &Value, rate: &str) -> u64 {
    let link = &s["link"];
    assert_eq!(link["rate"], rate, "{link}");
    assert_eq!(link["bridge_failures"].as_array().map(Vec::len), Some(0), "{link}");
    assert_eq!(s["integrity"]["link_decode_errors"], 0, "{link}");
    // The controller acted on samples that crossed the link, and the plant
    // on commands that came back.
    let ground_in = link["bridges"]["ground"]["streams"]["sample"]["frames"]
        .as_u64()
        .unwrap();
    let vehicle_in = link["bridges"]["vehicle"]["streams"]["command"]["frames"]
        .as_u64()
        .unwrap();
    assert!(ground_in > 0 && vehicle_in > 0, "{link}");
    assert!(s["integrity"]["command"]["accepted"].as_u64().unwrap() > 0, "{s}");
    assert!(s["latency_ns"]["network_sample"]["count"].as_u64().unwrap() > 0, "{s}");
    let (g, v) = (
        link["bytes"]["to_ground"].as_u64().unwrap(),
        link["bytes"]["to_vehicle"].as_u64().unwrap(),
    );
    assert!(g > 0 && v > 0, "{link}");
    g + v
}

fn self_triggered_sends_fewer_bytes_than_periodic_at(rate: &str) {
    let _turn = wall_clock_turn();
    let (a, b) = (tmpdir(), tmpdir());
    let st = link_run(a.path(), rate, "self-triggered");
    let p1 = link_run(b.path(), rate, "periodic");
    let (st_bytes, p1_bytes) = (wire_bytes(&st, rate), wire_bytes(&p1, rate));
    eprintln!(
        "{rate}: self-triggered {st_bytes} B ({} samples), periodic {p1_bytes} B ({} samples)",
        st["samples"], p1["samples"]
    );
    assert!(
        st_bytes < p1_bytes,
        "at {rate} self-triggered put {st_bytes} B on the wire, periodic {p1_bytes} B"
    );
}

#[test]
fn self_triggered_sends_fewer_bytes_than_periodic_at_1mbit() {
    require_link!("self_triggered_sends_fewer_bytes_than_periodic_at_1mbit");
    self_triggered_sends_fewer_bytes_than_periodic_at("1mbit");
}

#[test]
fn self_triggered_sends_fewer_bytes_than_periodic_unlimited() {
    require_link!("self_triggered_sends_fewer_bytes_than_periodic_unlimited");
    self_triggered_sends_fewer_bytes_than_periodic_at("unlimited");
}

/// One bridge per site carries every loop: each loop's samples reach the
/// ground's controller and its commands come back to its own plant, the
/// bridges' counts add up to the loops' own, and the run replays identical
/// loop by loop.
#[test]
fn four_loops_cross_one_link_each_on_its_own_keys_and_replay() {
    require_link!("four_loops_cross_one_link_each_on_its_own_keys_and_replay");
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    let dir = tmp.path();
    let out = link_selftrig(&[
        "run",
        "--out",
        dir.to_str().unwrap(),
        "--no-probe",
        "--policy",
        "adaptive",
        "--scenario",
        "gusty-hover",
        "--duration",
        "3",
        "--loops",
        "4",
        "--loops-seed",
        "5",
        "--link",
        "2mbit",
    ]);
    ok(&out);
    assert_link_gone(dir);
    let s = read_json(&dir.join("summary.json"));
    let wire = wire_bytes(&s, "2mbit");
    let loops = s["loops"].as_array().expect("per-loop figures");
    assert_eq!(loops.len(), 4, "{s}");
    let mut sampled = 0;
    for i in 0..4 {
        let l = read_json(&dir.join(format!("loop{i}")).join("summary.json"));
        let accepted = l["integrity"]["command"]["accepted"].as_u64().unwrap();
        let taken = l["integrity"]["sample"]["accepted"].as_u64().unwrap();
        assert!(
            accepted > 10 && taken > 10,
            "loop {i}: {accepted} commands applied, {taken} samples taken by the controller"
        );
        assert_eq!(l["integrity"]["command"]["duplicates"], 0, "loop {i}");
        let seen = &l["integrity"]["sample"];
        sampled += ["accepted", "stale", "duplicates", "non_finite"]
            .iter()
            .map(|k| seen[*k].as_u64().unwrap())
            .sum::<u64>();
        let rec = dir.join(format!("loop{i}")).join("record");
        for f in ["sample", "command", "ground-sample", "ground-command", "plant"] {
            assert!(
                rec.join(format!("{f}.iox2")).is_file(),
                "loop {i}: {f}.iox2 not recorded"
            );
        }
    }
    // Every sample the ground's bridge took reached its own loop's
    // controller (which classified each), and the bridges refused nothing.
    let ground = &s["link"]["bridges"]["ground"]["streams"]["sample"];
    assert_eq!(ground["frames"].as_u64().unwrap(), sampled, "{ground}");
    for site in ["vehicle", "ground"] {
        for (stream, c) in s["link"]["bridges"][site]["streams"].as_object().unwrap() {
            assert_eq!(
                (c["auth_failures"].as_u64(), c["decode_errors"].as_u64()),
                (Some(0), Some(0)),
                "{site} {stream}: {c}"
            );
        }
    }
    eprintln!("four loops through 2 Mbit/s: {sampled} samples, {wire} B on the wire");
    let compared = assert_identical(dir);
    assert!(compared.contains("4 loop(s)"), "{compared}");
}

#[test]
fn sigterm_to_the_launcher_removes_the_link() {
    require_link!("sigterm_to_the_launcher_removes_the_link");
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    let dir = tmp.path();
    let (launcher, link) = start_live_link(dir, true);
    // The checks see the live link, so they can fail.
    let ns = link["netns"]["vehicle"].as_str().unwrap().to_string();
    assert!(netns_exists(&ns), "live namespace {ns} not visible");
    assert!(interface_exists(link["netns"]["veth_ground"].as_str().unwrap()));
    launcher.signal(libc::SIGTERM);
    let out = launcher.wait(Duration::from_secs(60));
    assert!(!out.status.success(), "an interrupted run must not exit 0");
    assert!(!dir.join("summary.json").exists());
    assert_link_gone(dir);
}

/// A 20 s periodic run at 1 Mbit/s writing to `dir`, once it controls the
/// vehicle across the link; with `clean_up` its handle also removes what
/// it leaves if the test fails.
fn start_live_link(dir: &Path, clean_up: bool) -> (Child, Value) {
    let d = dir.to_str().unwrap();
    let args = [
        "run",
        "--no-probe",
        "--policy",
        "periodic",
        "--duration",
        "20",
        "--link",
        "1mbit",
        "--out",
        d,
    ];
    let mut launcher = if clean_up {
        link_launcher(&args)
    } else {
        spawn_selftrig(&args)
    };
    let link = wait_for_live_link(dir, &mut launcher);
    (launcher, link)
}

/// Wait until the link run in `dir` controls the vehicle across the link
/// (the vehicle's plant has taken commands that crossed it: its command
/// service is live); its `link.json`.
fn wait_for_live_link(dir: &Path, launcher: &mut Child) -> Value {
    wait_until("the link run to control the vehicle", Duration::from_secs(120), || {
        launcher.assert_running();
        let Ok(text) = std::fs::read_to_string(dir.join("link.json")) else {
            return false;
        };
        let Ok(link) = serde_json::from_str::<Value>(&text) else {
            return false;
        };
        let Some(run_id) = link["run_id"].as_str() else {
            return false;
        };
        let live = selftrig_runtime::ipc::run_resources(&format!("{run_id}-vehicle")).unwrap_or_default();
        dir.join("plant.log").exists() && live.iter().any(|r| r.contains("/command"))
    });
    read_json(&dir.join("link.json"))
}

/// A launcher killed with SIGKILL cannot remove its namespaces; the next
/// `--link` run finds them, removes them and says so in one line.
#[test]
fn a_sigkilled_launchers_namespaces_are_found_removed_and_reported() {
    require_link!("a_sigkilled_launchers_namespaces_are_found_removed_and_reported");
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    let dir = tmp.path().join("killed");
    // No clean-up on drop: what the killed launcher leaves is the test.
    let (mut launcher, link) = start_live_link(&dir, false);
    launcher.signal(libc::SIGKILL);
    wait_until("the SIGKILLed launcher to go", Duration::from_secs(30), || {
        launcher.try_status().is_some()
    });
    let names: Vec<String> = ["vehicle", "ground"]
        .iter()
        .map(|k| link["netns"][k].as_str().unwrap().to_string())
        .collect();
    for ns in &names {
        assert!(
            netns_exists(ns),
            "a SIGKILLed launcher's namespace {ns} is already gone: nothing to find"
        );
    }
    // The next run finds them, and says so.
    let next = tmp.path().join("next");
    let out = link_selftrig(&[
        "run",
        "--out",
        next.to_str().unwrap(),
        "--no-probe",
        "--policy",
        "periodic",
        "--duration",
        "1",
        "--link",
        "unlimited",
    ]);
    let text = ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    let said: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("an earlier, killed run left"))
        .collect();
    assert_eq!(said.len(), 1, "one line expected: {err}\n{text}");
    for ns in &names {
        assert!(said[0].contains(ns.as_str()), "{ns} not named: {}", said[0]);
        assert!(!netns_exists(ns), "{ns} still there after the next run");
    }
    for key in ["veth_vehicle", "veth_ground"] {
        let dev = link["netns"][key].as_str().unwrap();
        assert!(!interface_exists(dev), "veth {dev} left behind");
    }
    assert_link_gone(&next);
}

#[test]
fn link_refuses_sim_clock_and_bad_rates_in_one_line() {
    for (args, needle) in [
        (&["--clock", "sim", "--link", "1mbit"][..], "wall clock only"),
        (&["--link", "fast"][..], "invalid link rate"),
        (&["--link", "0kbit"][..], "must be between"),
        (&["--link", "1mbit", "--wait", "busy"][..], "--wait block only"),
    ] {
        let mut all = vec!["run", "--policy", "periodic", "--duration", "1", "--no-probe"];
        all.extend_from_slice(args);
        let out = selftrig(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

/// A self-triggered run of `duration` s at 1 Mbit/s with one injected
/// fault: it must succeed and leave nothing behind; returns its summary.
fn fault_run(fault: &str, duration: f64) -> Value {
    let tmp = tmpdir();
    let d = tmp.path().to_str().unwrap();
    let out = link_selftrig(&[
        "run",
        "--out",
        d,
        "--no-probe",
        "--policy",
        "self-triggered",
        "--duration",
        &duration.to_string(),
        "--link",
        "1mbit",
        "--inject",
        fault,
    ]);
    ok(&out);
    assert_link_gone(tmp.path());
    assert_link_run_replays(tmp.path());
    read_json(&tmp.path().join("summary.json"))
}

#[test]
fn a_link_outage_is_covered_by_the_failsafe_and_the_run_completes() {
    require_link!("a_link_outage_is_covered_by_the_failsafe_and_the_run_completes");
    let _turn = wall_clock_turn();
    let s = fault_run("link-down:300ms@1s", 3.0);
    let f = &s["faults"][0];
    assert_eq!(f["fault"], "link-down:300ms", "{f}");
    // No command can cross for 300 ms, far past the longest hold plus the
    // failsafe's grace: the vehicle must have flown on the failsafe.
    assert!(s["failsafe"]["engagements"].as_u64().unwrap() >= 1, "{}", s["failsafe"]);
    assert!(f["detected_at_s"].as_f64().is_some(), "{f}");
    // Once the link was up again, commands crossed it again: the failsafe
    // that the outage engaged was released before the end.
    let spans = s["failsafe"]["spans"].as_array().unwrap();
    assert!(
        spans
            .iter()
            .any(|sp| sp["start_s"].as_f64().unwrap() >= 0.9 && sp["end_s"].as_f64().is_some_and(|e| e < 3.0)),
        "{}",
        s["failsafe"]
    );
}

/// A bridge SIGKILLed mid-run is restarted by the launcher; the vehicle
/// flies the gap on its failsafe and the run completes.
fn a_killed_bridge_is_restarted(site: &str) {
    let _turn = wall_clock_turn();
    // The restart needs the launcher's backoff (graph.restart_backoff_s,
    // 10 ms), a new bridge process, its Zenoh session and the other site's
    // bridge finding it again (50-500 ms idle, seconds on a loaded
    // machine), and then the failsafe's release at the next command: the
    // run lasts 5 s past the kill, so "released before the end" tests the
    // restart, not how busy the machine was.
    const RUN_S: f64 = 6.0;
    let s = fault_run(&format!("kill:bridge:{site}@1s"), RUN_S);
    let link = &s["link"];
    let restarts = link["bridge_restarts"].as_array().unwrap();
    assert_eq!(restarts.len(), 1, "{link}");
    assert_eq!(restarts[0]["site"], site, "{link}");
    assert!(restarts[0]["reason"].as_str().unwrap().contains("SIGKILL"), "{link}");
    let back = restarts[0]["restarted_at_s"].as_f64().expect("the bridge came back");
    assert_eq!(s["restarts"]["bridge"], 1, "{}", s["restarts"]);
    let f = &s["faults"][0];
    assert_eq!(f["fault"], format!("kill:bridge:{site}"), "{f}");
    assert!(f["detected_at_s"].as_f64().is_some(), "{f}");
    // Commands crossed again once the bridge was back: a failsafe span
    // opened at the kill and closed before the end.
    let spans = s["failsafe"]["spans"].as_array().unwrap();
    assert!(
        spans.iter().any(|sp| sp["start_s"].as_f64().unwrap() >= 0.9
            && sp["end_s"].as_f64().is_some_and(|e| e >= back - 0.5 && e < RUN_S)),
        "restarted at {back} s; {}",
        s["failsafe"]
    );
    // Whatever crossed after the restart was accounted for.
    let cmd = &s["integrity"]["command"];
    assert!(cmd["accepted"].as_u64().unwrap() > 0, "{cmd}");
}

#[test]
fn a_killed_vehicle_bridge_is_restarted_and_the_run_completes() {
    require_link!("a_killed_vehicle_bridge_is_restarted_and_the_run_completes");
    a_killed_bridge_is_restarted("vehicle");
}

#[test]
fn a_killed_ground_bridge_is_restarted_and_the_run_completes() {
    require_link!("a_killed_ground_bridge_is_restarted_and_the_run_completes");
    a_killed_bridge_is_restarted("ground");
}

#[test]
fn link_down_without_a_link_is_refused_in_one_line() {
    let out = selftrig(&[
        "run",
        "--policy",
        "periodic",
        "--no-probe",
        "--inject",
        "link-down:200ms@1s",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("no link to take down"), "{err}");
}

#[test]
fn link_faults_parse_and_label_back() {
    use selftrig_runtime::launch::{Fault, FaultKind};
    use selftrig_runtime::link::Site;
    let f: Fault = "link-down:200ms@5s".parse().unwrap();
    assert_eq!(f.kind, FaultKind::LinkDown { ms: 200 });
    assert_eq!(f.at_s, 5.0);
    let back: Fault = format!("{}@5s", f.kind.label()).parse().unwrap();
    assert_eq!(back, f);
    for (spec, site) in [
        ("kill:bridge@2s", Site::Vehicle),
        ("kill:bridge:vehicle@2s", Site::Vehicle),
        ("kill:bridge:ground@2s", Site::Ground),
    ] {
        let f: Fault = spec.parse().unwrap();
        assert_eq!(f.kind, FaultKind::KillBridge { site }, "{spec}");
        let back: Fault = format!("{}@2s", f.kind.label()).parse().unwrap();
        assert_eq!(back, f);
    }
    for bad in [
        "kill:bridge:moon@1s",
        "link-down:-1ms@1s",
        "link-down:nanms@1s",
        "link-down:100000s@1s",
        "link-down@1s",
    ] {
        assert!(bad.parse::<Fault>().is_err(), "{bad}");
    }
}
