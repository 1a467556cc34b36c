//! The two-site graph through a shaped link (`selftrig run --link RATE`):
//! vehicle and ground in two network namespaces, a Zenoh bridge per site.
//! Needs root and iproute2; without them each test says why it skips.
#![cfg(feature = "link")]

mod common;

use common::*;
use selftrig_runtime::link::netns::{interface_exists, netns_exists};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn tmpdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// Why this machine cannot run a link, if it cannot.
fn cannot_link() -> Option<&'static str> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root (network namespaces need it)");
    }
    for (tool, why) in [("ip", "no `ip` (iproute2)"), ("tc", "no `tc` (iproute2)")] {
        if Command::new(tool).arg("-V").output().is_err() {
            return Some(why);
        }
    }
    None
}

macro_rules! require_link {
    () => {
        if let Some(why) = cannot_link() {
            eprintln!("skipping: {why}");
            return;
        }
    };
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
    let out = selftrig(&[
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
    read_json(&dir.join("summary.json"))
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
    require_link!();
    self_triggered_sends_fewer_bytes_than_periodic_at("1mbit");
}

#[test]
fn self_triggered_sends_fewer_bytes_than_periodic_unlimited() {
    require_link!();
    self_triggered_sends_fewer_bytes_than_periodic_at("unlimited");
}

#[test]
fn sigterm_to_the_launcher_removes_the_link() {
    require_link!();
    let _turn = wall_clock_turn();
    let tmp = tmpdir();
    let dir = tmp.path();
    let mut launcher = Command::new(EXE)
        .args([
            "run",
            "--no-probe",
            "--policy",
            "periodic",
            "--duration",
            "20",
            "--link",
            "1mbit",
            "--out",
            dir.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !dir.join("pids.json").exists() || !dir.join("plant.log").exists() {
        assert!(start.elapsed() < Duration::from_secs(60), "graph never started");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    // The checks see the live link, so they can fail.
    let link = read_json(&dir.join("link.json"));
    let ns = link["netns"]["vehicle"].as_str().unwrap().to_string();
    assert!(netns_exists(&ns), "live namespace {ns} not visible");
    assert!(interface_exists(link["netns"]["veth_ground"].as_str().unwrap()));
    // SAFETY: signalling the child we spawned.
    unsafe { libc::kill(launcher.id() as i32, libc::SIGTERM) };
    let until = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(s) = launcher.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < until, "the launcher did not stop");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(!status.success(), "an interrupted run must not exit 0");
    assert!(!dir.join("summary.json").exists());
    assert_link_gone(dir);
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

/// A 3 s self-triggered run at 1 Mbit/s with one injected fault: it must
/// succeed and leave nothing behind; returns its summary.
fn fault_run(fault: &str) -> Value {
    let tmp = tmpdir();
    let d = tmp.path().to_str().unwrap();
    let out = selftrig(&[
        "run",
        "--out",
        d,
        "--no-probe",
        "--policy",
        "self-triggered",
        "--duration",
        "3",
        "--link",
        "1mbit",
        "--inject",
        fault,
    ]);
    ok(&out);
    assert_link_gone(tmp.path());
    read_json(&tmp.path().join("summary.json"))
}

#[test]
fn a_link_outage_is_covered_by_the_failsafe_and_the_run_completes() {
    require_link!();
    let _turn = wall_clock_turn();
    let s = fault_run("link-down:300ms@1s");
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
    let s = fault_run(&format!("kill:bridge:{site}@1s"));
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
            && sp["end_s"].as_f64().is_some_and(|e| e >= back - 0.5 && e < 3.0)),
        "restarted at {back} s; {}",
        s["failsafe"]
    );
    // Whatever crossed after the restart was accounted for.
    let cmd = &s["integrity"]["command"];
    assert!(cmd["accepted"].as_u64().unwrap() > 0, "{cmd}");
}

#[test]
fn a_killed_vehicle_bridge_is_restarted_and_the_run_completes() {
    require_link!();
    a_killed_bridge_is_restarted("vehicle");
}

#[test]
fn a_killed_ground_bridge_is_restarted_and_the_run_completes() {
    require_link!();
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
