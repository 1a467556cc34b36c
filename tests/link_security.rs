//! The link as a door (issue 23): two launchers on loopback
//! (`run --site vehicle|ground`), and a third Zenoh session written with
//! Zenoh's own API, nothing of this repository's link code, acting as the
//! attacker: it watches, replays genuine frames, tampers with them and
//! forges new ones from the documented layout (`link/wire.rs`; for that
//! it is a peer the ground connects to as well, so it receives the ground's
//! commands as well as the vehicle's samples). None may
//! reach the actuators, each must be counted, and the vehicle must track as
//! it does without the attack. Plus the keys' refusals (one line, exit 2)
//! and the compact codec's effect on tracking (in process, same seeds).
#![cfg(feature = "link")]

mod common;

use common::*;
use serde_json::Value;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;
use zenoh::Wait;

/// `selftrig link keygen` into `dir`.
fn keygen(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    ok(&selftrig(&["link", "keygen", p.to_str().unwrap()]));
    p
}

fn vehicle(port: u16, key: &Path, dir: &Path, wait_s: &str) -> Child {
    vehicle_with(port, key, dir, wait_s, &[])
}

/// A vehicle with `extra` arguments (e.g. `--loops 2`).
fn vehicle_with(port: u16, key: &Path, dir: &Path, wait_s: &str, extra: &[&str]) -> Child {
    let mut cmd = Command::new(EXE);
    cmd.args([
        "run",
        "--site",
        "vehicle",
        "--zenoh-listen",
        &format!("tcp/127.0.0.1:{port}"),
        "--zenoh-wait-s",
        wait_s,
        "--link-key",
        key.to_str().unwrap(),
        "--no-probe",
        "--duration",
        "3",
        "--policy",
        "self-triggered",
        "--out",
        dir.to_str().unwrap(),
    ]);
    cmd.args(extra);
    Child::spawn(cmd, "the vehicle's launcher")
}

fn ground(port: u16, key: &Path, dir: &Path) -> Child {
    ground_also(port, None, key, dir)
}

/// A ground that also connects to `also` (an attacker's endpoint).
fn ground_also(port: u16, also: Option<u16>, key: &Path, dir: &Path) -> Child {
    let also = also.map(|p| format!("tcp/127.0.0.1:{p}"));
    let mut cmd = Command::new(EXE);
    cmd.arg("run")
        .args(also.iter().flat_map(|a| ["--zenoh-connect", a.as_str()]))
        .args([
            "--site",
            "ground",
            "--zenoh-connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--zenoh-wait-s",
            "60",
            "--link-key",
            key.to_str().unwrap(),
            "--json",
            "--out",
            dir.to_str().unwrap(),
        ]);
    Child::spawn(cmd, "the ground's launcher")
}

/// The vehicle's summary after both launchers succeeded.
fn finish(v: Child, g: Child, vdir: &Path) -> Value {
    let g = g.wait(DEFAULT_LIMIT);
    let v = v.wait(DEFAULT_LIMIT);
    if !v.status.success() {
        let logs: Vec<String> = ["bridge-vehicle.log"]
            .iter()
            .map(|f| std::fs::read_to_string(vdir.join(f)).unwrap_or_default())
            .collect();
        panic!(
            "vehicle failed: {}\nground: {}\nvehicle bridge: {logs:?}",
            String::from_utf8_lossy(&v.stderr),
            String::from_utf8_lossy(&g.stderr)
        );
    }
    ok(&g);
    read_json(&vdir.join("summary.json"))
}

/// An attacker's Zenoh session, a peer connected to the vehicle's
/// endpoint; with `listen`, also one the ground reaches (it connects there
/// too), so it receives the ground's commands as well as the vehicle's
/// samples.
fn attacker(port: u16, listen: Option<u16>) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    let mode = "\"peer\"";
    let listen = listen.map_or("[]".to_string(), |p| format!("[\"tcp/127.0.0.1:{p}\"]"));
    for (k, v) in [
        ("mode", mode.to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("connect/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
        ("listen/endpoints", listen),
    ] {
        c.insert_json5(k, &v).unwrap();
    }
    zenoh::open(c).wait().unwrap()
}

fn pos_rms(s: &Value) -> f64 {
    s["all"]["pos_rms_m"]
        .as_f64()
        .unwrap_or_else(|| panic!("no all.pos_rms_m: {s}"))
}

/// A run without anything else on the network: the reference.
fn baseline(tmp: &Path, key: &Path) -> f64 {
    let (vd, gd) = (tmp.join("base-v"), tmp.join("base-g"));
    let port = free_port();
    let v = vehicle(port, key, &vd, "60");
    let g = ground(port, key, &gd);
    let s = finish(v, g, &vd);
    assert_eq!(s["integrity"]["link_auth_failures"], 0, "{}", s["integrity"]);
    assert_eq!(s["integrity"]["link_replays"], 0, "{}", s["integrity"]);
    pos_rms(&s)
}

fn within(attacked: f64, base: f64, what: &str) {
    // 1.2x, with a floor of 1 mm for runs that track to a fraction of one.
    assert!(
        attacked <= (1.2 * base).max(base + 1e-3),
        "{what}: tracked {attacked} m RMS against {base} m without it"
    );
}

/// A reference run, then a vehicle waiting for its ground with a third
/// session already joined to it, well before any ground exists.
struct Stage {
    _tmp: tempfile::TempDir,
    key: PathBuf,
    base: f64,
    vd: PathBuf,
    gd: PathBuf,
    /// Where the ground connects.
    port: u16,
    /// Where it connects too (the attacker's listening endpoint).
    also: Option<u16>,
    v: Child,
    z: zenoh::Session,
}

fn stage(on_the_path: bool) -> Stage {
    let tmp = tempfile::tempdir().unwrap();
    let key = keygen(tmp.path(), "k");
    let base = baseline(tmp.path(), &key);
    let (vd, gd) = (tmp.path().join("v"), tmp.path().join("g"));
    let port = free_port();
    let v = vehicle(port, &key, &vd, "60");
    // The attacker dials the vehicle once it listens.
    wait_until("the vehicle's Zenoh listener", Duration::from_secs(60), || {
        std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
    });
    let also = on_the_path.then(free_port);
    let z = attacker(port, also);
    Stage {
        _tmp: tmp,
        key,
        base,
        vd,
        gd,
        port,
        also,
        v,
        z,
    }
}

#[test]
fn a_passive_subscriber_before_the_ground_changes_nothing() {
    let _turn = wall_clock_turn();
    let Stage {
        _tmp,
        key,
        base,
        vd,
        gd,
        port,
        v,
        z,
        ..
    } = stage(false);
    let seen = Arc::new(AtomicU64::new(0));
    let s2 = seen.clone();
    let _sub = z
        .declare_subscriber("selftrig/**")
        .callback(move |s| {
            if s.key_expr().as_str().ends_with("/sample") {
                s2.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .unwrap();
    // Two seconds of watching before any ground: nothing may flow.
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(seen.load(Ordering::Relaxed), 0, "no sample flows before a ground pairs");
    let g = ground(port, &key, &gd);
    let s = finish(v, g, &vd);
    assert!(seen.load(Ordering::Relaxed) > 100, "the observer did watch the run");
    within(pos_rms(&s), base, "with a passive observer");
    assert!(s["integrity"]["command"]["accepted"].as_u64().unwrap() > 0, "{s}");
}

/// What the attacker did.
#[derive(Default)]
struct Attack {
    replayed: AtomicU64,
    tampered: AtomicU64,
    forged: AtomicU64,
    untagged: AtomicU64,
}

const HEADER: usize = 20;
const TAG: usize = 8;

fn fix_crc(f: &mut [u8]) {
    let n = f.len();
    let crc = crc32(&f[..n - 4]);
    f[n - 4..].copy_from_slice(&crc.to_le_bytes());
}

/// CRC-32 (IEEE), bitwise: the attacker's own, from the documented layout.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0xEDB8_8320 } else { c >> 1 };
        }
    }
    !c
}

/// Replay, tamper with and forge frames of each genuine one on `keyexpr`
/// (`selftrig/*/command` or `.../sample`), until `stop`.
fn attack(
    z: &zenoh::Session,
    keyexpr: &str,
    forge: bool,
    stop: Arc<AtomicBool>,
    did: Arc<Attack>,
) -> std::thread::JoinHandle<()> {
    let (tx, rx) = mpsc::channel::<(String, Vec<u8>)>();
    let sub = z
        .declare_subscriber(keyexpr)
        .callback(move |s| {
            let _ = tx.send((s.key_expr().as_str().to_string(), s.payload().to_bytes().to_vec()));
        })
        .wait()
        .unwrap();
    let z = z.clone();
    std::thread::spawn(move || {
        let _sub = sub;
        // Our own puts come back to our subscriber: skip them.
        let mut ours: HashSet<Vec<u8>> = HashSet::new();
        while !stop.load(Ordering::Relaxed) {
            let Ok((k, f)) = rx.recv_timeout(Duration::from_millis(50)) else {
                continue;
            };
            if ours.remove(&f) || f.len() < HEADER + TAG + 4 {
                continue;
            }
            let mut put = |bytes: Vec<u8>, n: &AtomicU64| {
                ours.insert(bytes.clone());
                if z.put(&k, bytes).wait().is_ok() {
                    n.fetch_add(1, Ordering::Relaxed);
                }
            };
            // The genuine frame again, byte for byte.
            put(f.clone(), &did.replayed);
            if !forge {
                continue;
            }
            // Its payload changed (forces zeroed), the CRC made valid.
            let mut t = f.clone();
            let n = t.len();
            for b in &mut t[HEADER + 17..n - TAG - 4] {
                *b = 0;
            }
            fix_crc(&mut t);
            put(t, &did.tampered);
            // A new frame: the next sequence number, a made-up tag.
            let mut g = f.clone();
            let seq = u32::from_le_bytes(g[8..12].try_into().unwrap()).wrapping_add(1);
            g[8..12].copy_from_slice(&seq.to_le_bytes());
            for (i, b) in g[n - TAG - 4..n - 4].iter_mut().enumerate() {
                *b = (seq as u8).wrapping_mul(31).wrapping_add(i as u8);
            }
            fix_crc(&mut g);
            put(g, &did.forged);
            // And one with no tag at all (header, payload, CRC).
            let mut u = f[..n - TAG - 4].to_vec();
            u.extend_from_slice(&[0; 4]);
            fix_crc(&mut u);
            put(u, &did.untagged);
        }
    })
}

#[test]
fn forged_replayed_and_tampered_frames_never_reach_the_actuators() {
    let _turn = wall_clock_turn();
    let Stage {
        _tmp,
        key,
        base,
        vd,
        gd,
        port,
        also,
        v,
        z,
    } = stage(true);
    let stop = Arc::new(AtomicBool::new(false));
    let (on_commands, on_samples) = (Arc::new(Attack::default()), Arc::new(Attack::default()));
    let a1 = attack(&z, "selftrig/*/command", true, stop.clone(), on_commands.clone());
    let a2 = attack(&z, "selftrig/*/sample", false, stop.clone(), on_samples.clone());
    let g = ground_also(port, also, &key, &gd);
    let s = finish(v, g, &vd);
    stop.store(true, Ordering::Relaxed);
    a1.join().unwrap();
    a2.join().unwrap();
    let n = |a: &AtomicU64| a.load(Ordering::Relaxed);
    let (replayed, tampered, forged) = (
        n(&on_commands.replayed),
        n(&on_commands.tampered),
        n(&on_commands.forged),
    );
    assert!(
        replayed > 50 && tampered > 50 && forged > 50,
        "the attack ran: {replayed} {tampered} {forged}"
    );
    let i = &s["integrity"];
    let veh = &s["link"]["bridges"]["vehicle"]["streams"]["command"];
    eprintln!(
        "attack on commands: {replayed} replayed, {tampered} tampered, {forged} forged, {} untagged; vehicle bridge: {veh}; position RMS {} m (without: {base} m)",
        n(&on_commands.untagged),
        pos_rms(&s)
    );
    let gnd = &s["link"]["bridges"]["ground"];
    // Each refused and counted at the vehicle's bridge (a frame the
    // attacker put while the link queue was full may be lost, never passed).
    let auth = veh["auth_failures"].as_u64().unwrap();
    let replays = veh["replays"].as_u64().unwrap();
    assert!(
        auth >= (tampered + forged) * 9 / 10,
        "auth failures {auth} of {tampered} + {forged}: {veh}"
    );
    assert!(replays >= replayed * 9 / 10, "replays {replays} of {replayed}: {veh}");
    assert!(veh["decode_errors"].as_u64().unwrap() > 0, "untagged frames: {veh}");
    assert!(i["link_auth_failures"].as_u64().unwrap() >= auth, "{i}");
    // None reached the plant: it took only the ground's genuine commands,
    // each once (a replay or a forged next sequence would show as a duplicate).
    let sent = gnd["streams"]["command"]["frames"].as_u64().unwrap();
    let plant = &i["command"];
    assert!(plant["accepted"].as_u64().unwrap() <= sent, "{plant} vs {sent} sent");
    assert_eq!(plant["duplicates"], 0, "{plant}");
    // The replayed samples were refused by the ground's bridge.
    let gs = &gnd["streams"]["sample"];
    assert!(
        gs["replays"].as_u64().unwrap() >= n(&on_samples.replayed) * 9 / 10,
        "{gs}"
    );
    assert_eq!(i["sample"]["duplicates"], 0, "{}", i["sample"]);
    within(pos_rms(&s), base, "under attack");
}

/// Two loops through one pair of bridges across two launchers: an attacker
/// on the path copies every genuine command of loop 0 onto loop 1's key
/// and of loop 1 onto loop 0's. Each loop's frames carry its own key, so
/// every copy fails its tag at the vehicle's bridge, is counted, and never
/// reaches a plant; both loops fly on their own commands.
#[test]
fn a_frame_moved_to_another_loop_is_refused() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let key = keygen(tmp.path(), "k");
    let (vd, gd) = (tmp.path().join("v"), tmp.path().join("g"));
    let port = free_port();
    let v = vehicle_with(port, &key, &vd, "60", &["--loops", "2", "--loops-seed", "3"]);
    wait_until("the vehicle's Zenoh listener", Duration::from_secs(60), || {
        std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
    });
    let also = free_port();
    let z = attacker(port, Some(also));
    let moved = Arc::new(AtomicU64::new(0));
    let (tx, rx) = mpsc::channel::<(String, Vec<u8>)>();
    let _sub = z
        .declare_subscriber("selftrig/*/*/command")
        .callback(move |s| {
            let _ = tx.send((s.key_expr().as_str().to_string(), s.payload().to_bytes().to_vec()));
        })
        .wait()
        .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let mover = {
        let (z, stop, moved) = (z.clone(), stop.clone(), moved.clone());
        std::thread::spawn(move || {
            let mut ours: HashSet<Vec<u8>> = HashSet::new();
            while !stop.load(Ordering::Relaxed) {
                let Ok((k, f)) = rx.recv_timeout(Duration::from_millis(50)) else {
                    continue;
                };
                if ours.remove(&f) {
                    continue;
                }
                let other = if k.contains("/loop0/") {
                    k.replace("/loop0/", "/loop1/")
                } else {
                    k.replace("/loop1/", "/loop0/")
                };
                ours.insert(f.clone());
                if z.put(&other, f).wait().is_ok() {
                    moved.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
    };
    let g = ground_also(port, Some(also), &key, &gd);
    let s = finish(v, g, &vd);
    stop.store(true, Ordering::Relaxed);
    mover.join().unwrap();
    let moved = moved.load(Ordering::Relaxed);
    let veh = &s["link"]["bridges"]["vehicle"]["streams"]["command"];
    eprintln!("{moved} commands moved to the other loop; vehicle bridge: {veh}");
    assert!(moved > 50, "the attack ran: {moved} moved");
    let auth = veh["auth_failures"].as_u64().unwrap();
    assert!(auth >= moved * 9 / 10, "auth failures {auth} of {moved} moved: {veh}");
    assert_eq!(s["loops"].as_array().map(Vec::len), Some(2), "{s}");
    let sent = s["link"]["bridges"]["ground"]["streams"]["command"]["frames"]
        .as_u64()
        .unwrap();
    let mut applied = 0;
    for i in 0..2 {
        let l = read_json(&vd.join(format!("loop{i}")).join("summary.json"));
        let c = &l["integrity"]["command"];
        assert!(
            c["accepted"].as_u64().unwrap() > 10,
            "loop {i} flew on its commands: {c}"
        );
        assert_eq!(c["duplicates"], 0, "loop {i}: {c}");
        applied += c["accepted"].as_u64().unwrap();
    }
    assert!(applied <= sent, "{applied} applied of {sent} genuine commands");
}

#[test]
fn a_second_ground_is_refused_and_the_run_goes_on() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let key = keygen(tmp.path(), "k");
    let base = baseline(tmp.path(), &key);
    let (vd, g1d, g2d) = (tmp.path().join("v"), tmp.path().join("g1"), tmp.path().join("g2"));
    let port = free_port();
    let v = vehicle(port, &key, &vd, "60");
    let g1 = ground(port, &key, &g1d);
    // The second ground, with the right key, once the first has paired.
    let paired = vd.join("pairing-vehicle.json");
    wait_until("the first ground's pairing", Duration::from_secs(30), || {
        paired.exists()
    });
    let g2 = ground(port, &key, &g2d).wait(DEFAULT_LIMIT);
    let err2 = String::from_utf8_lossy(&g2.stderr);
    assert!(!g2.status.success(), "{err2}");
    assert!(err2.contains("paired with another ground"), "{err2}");
    let s = finish(v, g1, &vd);
    assert_eq!(s["integrity"]["link_refused_grounds"], 1, "{}", s["integrity"]);
    let refused = &s["link"]["bridges"]["vehicle"]["refused_grounds"];
    assert_eq!(refused.as_array().map(Vec::len), Some(1), "{refused}");
    assert!(std::fs::read_to_string(vd.join("bridge-vehicle.log"))
        .unwrap()
        .contains("refused a second ground"));
    within(pos_rms(&s), base, "with a second ground refused");
}

fn assert_one_line(out: &std::process::Output, needle: &str, what: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{what}: {err}");
    assert!(err.contains(needle), "{what}: {err}");
    assert_eq!(
        err.trim().lines().filter(|l| l.starts_with("error")).count(),
        1,
        "{what}: {err}"
    );
}

#[test]
fn bad_keys_get_one_line_and_exit_2() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let good = keygen(d, "good");
    let mode = std::fs::metadata(&good).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    assert_one_line(
        &selftrig(&["link", "keygen", good.to_str().unwrap()]),
        "exists already",
        "keygen over a key",
    );
    let write = |name: &str, text: &str, mode: u32| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        p
    };
    let open = write("open", &std::fs::read_to_string(&good).unwrap(), 0o644);
    let short = write("short", "00112233445566778899aabbccddeeff\n", 0o600);
    let nothex = write("nothex", &"zz".repeat(32), 0o600);
    let unreadable = d.join("a-directory");
    std::fs::create_dir(&unreadable).unwrap();
    std::fs::set_permissions(&unreadable, std::fs::Permissions::from_mode(0o700)).unwrap();
    let missing = d.join("missing");
    let site = |s: &str, key: Option<&Path>| {
        let mut args = vec!["run".to_string(), "--no-probe".into(), "--site".into(), s.into()];
        args.extend(match s {
            "vehicle" => ["--zenoh-listen".to_string(), "tcp/127.0.0.1:1".into()],
            _ => ["--zenoh-connect".to_string(), "tcp/127.0.0.1:1".into()],
        });
        if let Some(k) = key {
            args.extend(["--link-key".to_string(), k.to_str().unwrap().into()]);
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        selftrig(&args)
    };
    for s in ["vehicle", "ground"] {
        assert_one_line(&site(s, None), "needs --link-key", s);
        assert_one_line(&site(s, Some(&missing)), "no such file", s);
        assert_one_line(&site(s, Some(&unreadable)), "cannot be read", s);
        assert_one_line(&site(s, Some(&short)), "too short", s);
        assert_one_line(&site(s, Some(&nothex)), "not a hexadecimal key", s);
        assert_one_line(&site(s, Some(&open)), "lets others read", s);
    }
}

#[test]
fn a_ground_with_another_key_gets_one_line_and_exit_2_and_the_run_goes_on() {
    let _turn = wall_clock_turn();
    let tmp = tempfile::tempdir().unwrap();
    let key = keygen(tmp.path(), "k");
    let other = keygen(tmp.path(), "other");
    let (vd, gd, wd) = (tmp.path().join("v"), tmp.path().join("g"), tmp.path().join("w"));
    let port = free_port();
    let v = vehicle(port, &key, &vd, "60");
    let wrong = ground(port, &other, &wd).wait(DEFAULT_LIMIT);
    assert_one_line(&wrong, "different keys", "a ground with another key");
    // The vehicle waits on, and flies with the right ground.
    let g = ground(port, &key, &gd);
    let s = finish(v, g, &vd);
    assert!(s["integrity"]["command"]["accepted"].as_u64().unwrap() > 0, "{s}");
}

/// The compact wire (f32 states, fixed-point forces, the schedule derived
/// from the command) moves tracking by less than 1 %: every sample and
/// command of an in-process run goes through the codec and back.
#[test]
fn the_compact_encoding_changes_tracking_by_less_than_one_percent() {
    use selftrig_runtime::inproc::Lockstep;
    use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
    use selftrig_runtime::scenario::Scenario;
    for name in ["paper-helix", "gusty-hover"] {
        let sc = Scenario::load(name).unwrap();
        let spec = PolicySpec::resolve(&sc, &PolicyOverrides::default()).unwrap();
        let run = |wire: bool| {
            let mut l = Lockstep::new(&sc, &spec, sc.ticks() as usize).unwrap();
            if wire {
                l = l.through_the_wire();
            }
            l.run().unwrap();
            l.into_output(&sc, &spec).summary
        };
        let (plain, wire) = (run(false), run(true));
        for (what, a, b) in [
            (
                "perturbed position RMS",
                plain.perturbed.pos_rms_m,
                wire.perturbed.pos_rms_m,
            ),
            (
                "perturbed attitude RMS",
                plain.perturbed.att_rms_rad,
                wire.perturbed.att_rms_rad,
            ),
            ("whole-run position RMS", plain.all.pos_rms_m, wire.all.pos_rms_m),
        ] {
            let rel = (b - a).abs() / a;
            assert!(
                rel < 0.01,
                "{name}: {what} {a} -> {b} through the wire ({:.3} %)",
                rel * 100.0
            );
        }
        assert!(wire.bounded, "{name}");
    }
}
