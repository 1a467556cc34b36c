//! One graph across two machines (`selftrig run --site vehicle|ground`):
//! two launchers, each running its own site's nodes and bridge, meeting over
//! Zenoh TCP. Here both run on this machine over loopback: the same code
//! and handshake as across two hosts (no namespaces, no root), with the
//! sites kept apart by their iceoryx2 prefixes, so the bridges are the only
//! path between them.
#![cfg(feature = "link")]

mod common;

use common::*;
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// The tests this machine may not be able to run, and why not.
fn cannot_run() -> Vec<(&'static str, String)> {
    let mut out = Vec::new();
    if let Some(why) = cannot_netns() {
        out.push(("two_launchers_in_two_network_namespaces_meet_over_a_shaped_link", why));
    }
    if let Some(why) = cannot_shift_clock() {
        out.push((
            "a_known_clock_offset_between_the_sites_is_recovered_within_its_bound",
            why,
        ));
    }
    out
}

#[test]
fn no_two_site_test_is_skipped() {
    no_test_is_skipped(&cannot_run());
}

/// Why this machine cannot start a process whose CLOCK_MONOTONIC runs
/// ahead of ours (a time namespace: `unshare --time`, root, Linux 5.6+).
fn cannot_shift_clock() -> Option<String> {
    let out = Command::new("unshare")
        .args(["--time", "--monotonic", "1", "--fork", "true"])
        .output();
    match out {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(format!(
            "`unshare --time` refused (root and Linux 5.6+ needed): {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Some(format!("no `unshare` (util-linux): {e}")),
    }
}

/// No process this site started and no iceoryx2 resource of it is left.
fn assert_site_gone(dir: &Path, site: &str) {
    let pids = read_json(&dir.join("pids.json"));
    for pid in pids["all"].as_array().expect("all pids") {
        let pid = pid.as_u64().unwrap() as u32;
        assert!(!pid_alive(pid), "{site}: node {pid} outlived its launcher");
    }
    let link = read_json(&dir.join("link.json"));
    assert_bridges_gone(&link);
    let id = format!("{}-{site}", link["run_id"].as_str().expect("run_id"));
    let left = selftrig_runtime::ipc::run_resources(&id).expect("listing iceoryx2 resources");
    assert!(left.is_empty(), "{site}: iceoryx2 resources left: {left:?}");
}

/// Where the two launchers run and meet.
struct Hosts<'a> {
    /// Each launcher's network namespace (vehicle, ground), or both here.
    netns: Option<(&'a str, &'a str)>,
    /// The vehicle's address as the ground reaches it.
    vehicle_addr: &'a str,
    /// The ground's CLOCK_MONOTONIC runs this many seconds ahead of the
    /// vehicle's (a time namespace), as two machines' clocks differ.
    ground_ahead_s: Option<u64>,
}

const LOOPBACK: Hosts = Hosts {
    netns: None,
    vehicle_addr: "127.0.0.1",
    ground_ahead_s: None,
};

/// A launcher's command: in network namespace `ns`, with its monotonic
/// clock `ahead_s` ahead, as given.
fn launcher(ns: Option<&str>, ahead_s: Option<u64>) -> Command {
    let mut argv: Vec<String> = Vec::new();
    if let Some(ns) = ns {
        argv.extend(["ip", "netns", "exec", ns].map(String::from));
    }
    if let Some(s) = ahead_s {
        argv.extend(["unshare", "--time", "--monotonic", &s.to_string(), "--fork"].map(String::from));
    }
    argv.push(EXE.into());
    let mut c = Command::new(&argv[0]);
    c.args(&argv[1..]);
    c
}

/// A fresh link key (`selftrig link keygen`), as both machines would hold it.
fn link_key(dir: &Path) -> String {
    let key = dir.join("link.key");
    ok(&selftrig(&["link", "keygen", key.to_str().unwrap()]));
    key.to_str().unwrap().to_string()
}

/// Vehicle and ground launchers of one run; both must succeed.
fn two_sites(hosts: &Hosts, vehicle_dir: &Path, ground_dir: &Path, vehicle_extra: &[&str]) -> (Value, Value) {
    let port = if hosts.netns.is_some() { 7447 } else { free_port() };
    let listen = format!("tcp/{}:{port}", hosts.vehicle_addr);
    let key = link_key(vehicle_dir);
    let mut args = vec![
        "run",
        "--link-key",
        &key,
        "--site",
        "vehicle",
        "--zenoh-listen",
        &listen,
        "--zenoh-wait-s",
        "60",
        "--no-probe",
        "--duration",
        "3",
        "--out",
        vehicle_dir.to_str().unwrap(),
    ];
    args.extend_from_slice(vehicle_extra);
    let mut vehicle = launcher(hosts.netns.map(|n| n.0), None);
    vehicle.args(&args);
    let vehicle = Child::spawn(vehicle, "the vehicle's launcher");
    // The ground may start before or after the vehicle listens: it keeps
    // asking for the offer. Both are read as they print (neither can block
    // on a full pipe) and killed with what they started if the test fails.
    let mut ground = launcher(hosts.netns.map(|n| n.1), hosts.ground_ahead_s);
    ground.args([
        "run",
        "--site",
        "ground",
        "--zenoh-connect",
        &listen,
        "--zenoh-wait-s",
        "60",
        "--link-key",
        &key,
        "--json",
        "--out",
        ground_dir.to_str().unwrap(),
    ]);
    let ground = Child::spawn(ground, "the ground's launcher");
    // A 3 s run, up to 60 s to meet, and teardown: well within the limit.
    let limit = Duration::from_secs(300);
    let ground = ground.wait(limit);
    let vehicle = vehicle.wait(limit);
    ok(&vehicle);
    let ground_out: Value = serde_json::from_str(&ok(&ground)).expect("ground --json");
    assert_site_gone(vehicle_dir, "vehicle");
    assert_site_gone(ground_dir, "ground");
    (read_json(&vehicle_dir.join("summary.json")), ground_out)
}

/// Two network stacks joined by a shaped veth, as two hosts on a 1 Mbit/s
/// link: each launcher in its own namespace (root and iproute2 needed; the
/// test says why it skips without them).
#[test]
fn two_launchers_in_two_network_namespaces_meet_over_a_shaped_link() {
    use selftrig_runtime::link::netns::{NetnsGuard, VEHICLE_ADDR};
    use selftrig_runtime::link::{LinkRate, Site};
    if skipped(
        "two_launchers_in_two_network_namespaces_meet_over_a_shaped_link",
        cannot_netns(),
    ) {
        return;
    }
    let _turn = wall_clock_turn();
    let guard = NetnsGuard::create(
        &format!("hosts-{}", std::process::id()),
        "1mbit".parse::<LinkRate>().unwrap(),
    )
    .expect("namespaces");
    let names = guard.names();
    let hosts = Hosts {
        netns: Some((names.netns(Site::Vehicle), names.netns(Site::Ground))),
        vehicle_addr: VEHICLE_ADDR,
        ground_ahead_s: None,
    };
    let (v, g) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (s, ground) = two_sites(&hosts, v.path(), g.path(), &["--policy", "self-triggered"]);
    assert_eq!(ground["run_id"], s["run_id"]);
    assert!(s["integrity"]["command"]["accepted"].as_u64().unwrap() > 0, "{s}");
    // The traffic went through the veth, not a shortcut: the vehicle's end
    // sent at least the sample frames the vehicle's bridge put on Zenoh.
    let sent = guard.counters(Site::Vehicle).expect("veth counters").tx_bytes;
    let frames = s["link"]["bytes"]["to_ground"].as_u64().unwrap();
    assert!(
        frames > 0 && sent >= frames,
        "veth sent {sent} B, bridge frames {frames} B"
    );
}

#[test]
fn one_graph_runs_across_two_launchers_and_the_vehicle_merges_it() {
    let _turn = wall_clock_turn();
    let (v, g) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (s, ground) = two_sites(&LOOPBACK, v.path(), g.path(), &["--policy", "self-triggered"]);
    // One run: the ground joined the vehicle's run id and policy.
    assert_eq!(ground["run_id"], s["run_id"], "{ground}");
    assert_eq!(ground["policy"], s["label"], "{ground}");
    // The vehicle's summary holds the ground's controller: the report that
    // crossed is the ground's own, byte for byte.
    let here = std::fs::read(v.path().join("controller.json")).unwrap();
    let there = std::fs::read(g.path().join("controller.json")).unwrap();
    assert_eq!(here, there, "the controller report changed on the way");
    let activations = s["activations"].as_u64().unwrap();
    assert!(activations > 0, "{s}");
    assert_eq!(ground["controller"]["activations"].as_u64(), Some(activations));
    assert!(s["cpu_s"]["controller"].as_f64().unwrap() > 0.0, "{}", s["cpu_s"]);
    // Every message crossed: the controller answered samples from the
    // vehicle and the plant acted on commands from the ground.
    assert!(s["integrity"]["command"]["accepted"].as_u64().unwrap() > 0, "{s}");
    assert_eq!(s["integrity"]["link_decode_errors"], 0);
    assert_eq!(s["samples"], s["messages"]["sample"], "{s}");
    // Both bridges' reports are in the vehicle's summary (the clock offset
    // is checked where the clocks differ: see the time-namespace test).
    let link = &s["link"];
    assert!(link["bridges"]["ground"]["clock_offset"].is_object(), "{link}");
    assert!(link["bridges"]["vehicle"]["peer_failures"].is_null(), "{link}");
    assert_hops_in_the_receivers_clock(&s);
    // Bytes per direction from the bridges' frames.
    assert!(link["bytes"]["to_ground"].as_u64().unwrap() > 0, "{link}");
    assert!(link["bytes"]["to_vehicle"].as_u64().unwrap() > 0, "{link}");
    // Each site keeps its own run directory.
    assert!(g.path().join("offer.json").exists());
    assert!(g.path().join("node-config-ground.json").exists());
    assert!(!g.path().join("plant.json").exists());
}

/// Timestamps crossed in the receiver's clock: the one-way hops are
/// positive and shorter than the round trip they are part of.
fn assert_hops_in_the_receivers_clock(s: &Value) {
    let lat = &s["latency_ns"];
    let e2e = lat["e2e"]["p50"].as_u64().unwrap();
    for hop in ["network_sample", "network_command", "sampler_to_controller"] {
        let p50 = lat[hop]["p50"].as_u64().unwrap();
        assert!(p50 > 0 && p50 < e2e, "{hop} p50 {p50} ns vs e2e {e2e} ns: {lat}");
    }
}

/// Two machines' clocks differ: the ground's runs 5000 s ahead (its own
/// time namespace, so its nodes and bridge all read the shifted clock).
/// The ground's bridge must find that offset, with its sign, within its
/// own bound (half the probe's round trip), and every timestamp that
/// crossed must still land in the receiver's clock.
#[test]
fn a_known_clock_offset_between_the_sites_is_recovered_within_its_bound() {
    if skipped(
        "a_known_clock_offset_between_the_sites_is_recovered_within_its_bound",
        cannot_shift_clock(),
    ) {
        return;
    }
    const AHEAD_S: u64 = 5000;
    let _turn = wall_clock_turn();
    let hosts = Hosts {
        ground_ahead_s: Some(AHEAD_S),
        ..LOOPBACK
    };
    let (v, g) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (s, ground) = two_sites(&hosts, v.path(), g.path(), &["--policy", "self-triggered"]);
    assert_eq!(ground["run_id"], s["run_id"], "{ground}");
    let clock = &s["link"]["bridges"]["ground"]["clock_offset"];
    let (offset, rtt) = (clock["offset_ns"].as_i64().unwrap(), clock["rtt_ns"].as_u64().unwrap());
    // ground = vehicle + offset
    let injected = (AHEAD_S * 1_000_000_000) as i64;
    assert!(rtt > 0, "{clock}");
    assert!(
        (offset - injected).unsigned_abs() <= rtt / 2,
        "estimated {offset} ns, injected {injected} ns, bound {} ns: {clock}",
        rtt / 2
    );
    assert!(s["integrity"]["command"]["accepted"].as_u64().unwrap() > 0, "{s}");
    assert_hops_in_the_receivers_clock(&s);
}

#[test]
fn a_ground_with_no_vehicle_gives_up_in_one_line_and_leaves_nothing() {
    let g = tempfile::tempdir().unwrap();
    let port = free_port();
    let key = link_key(g.path());
    let out = selftrig(&[
        "run",
        "--link-key",
        &key,
        "--site",
        "ground",
        "--zenoh-connect",
        &format!("tcp/127.0.0.1:{port}"),
        "--zenoh-wait-s",
        "2",
        "--out",
        g.path().to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert_one_line_error(&out, "offer from the vehicle");
    assert_bridges_gone(&read_json(&g.path().join("link.json")));
}

#[test]
fn site_flags_are_refused_in_one_line() {
    for (args, needle) in [
        (&["--site", "vehicle"][..], "needs where to meet"),
        (
            &["--site", "vehicle", "--zenoh-listen", "udp/0.0.0.0:7447"][..],
            "expected tcp/HOST:PORT",
        ),
        (
            &["--site", "vehicle", "--zenoh-listen", "tcp/0.0.0.0:0"][..],
            "expected tcp/HOST:PORT",
        ),
        (
            &[
                "--site",
                "ground",
                "--zenoh-connect",
                "tcp/h:7447",
                "--policy",
                "periodic",
            ][..],
            "drop --policy",
        ),
        (
            &[
                "--site",
                "vehicle",
                "--zenoh-listen",
                "tcp/h:7447",
                "--inject",
                "kill:controller@1s",
            ][..],
            "not on this site",
        ),
        (
            &[
                "--site",
                "vehicle",
                "--zenoh-listen",
                "tcp/h:7447",
                "--inject",
                "link-down:100ms@1s",
            ][..],
            "no veth of ours",
        ),
        (
            &[
                "--site",
                "vehicle",
                "--zenoh-listen",
                "tcp/h:7447",
                "--zenoh-wait-s",
                "1e300",
            ][..],
            "between 1 and 86400",
        ),
        (
            &["--site", "vehicle", "--zenoh-listen", "tcp/h:7447", "--clock", "sim"][..],
            "wall clock only",
        ),
        (&["--site", "vehicle", "--link", "1mbit"][..], "cannot be used with"),
        (&["--zenoh-listen", "tcp/h:7447"][..], "--site"),
    ] {
        let mut all = vec!["run", "--no-probe"];
        all.extend_from_slice(args);
        let out = selftrig(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert_eq!(
            err.trim().lines().filter(|l| l.starts_with("error")).count(),
            1,
            "{args:?}: {err}"
        );
    }
}
