//! The bridge process of one site (`selftrig node bridge --config FILE`):
//! a local iceoryx2 subscriber or publisher per forwarded stream on one
//! side, a Zenoh publisher or subscriber on the other.
//!
//! | site    | iceoryx2 -> Zenoh | Zenoh -> iceoryx2     |
//! |---------|-------------------|-----------------------|
//! | vehicle | `sample`          | `command`, `schedule` |
//! | ground  | `command`, `schedule` | `sample`          |
//!
//! One plain thread per stream, each owning its iceoryx2 ports (its own
//! iceoryx2 node); Zenoh is used through its blocking `Wait` API, so the
//! bridge needs no async runtime of its own (Zenoh runs its own threads).
//!
//! Hot path, per message: the uplink encodes into a stack buffer and puts
//! it (`ZBytes::from(&[u8])` copies the frame into a buffer Zenoh owns: the
//! one allocation on our side, plus whatever Zenoh does inside); the
//! downlink reads the received payload in place when it is one slice
//! (`ZBytes::to_bytes` borrows), decodes into a scratch message allocated
//! once, and copies it into the loaned iceoryx2 sample (a command: its
//! valid forces only). A frame that does not decode is counted and dropped:
//! it never reaches a publisher.
//!
//! Control plane as for every node: `READY` once both sides are connected
//! (every Zenoh publisher has its remote subscriber, every local port is
//! open), heartbeats every 250 ms, the report `DIR/bridge-<site>.json`,
//! then `DONE`; a `STOP` line or a closed stdin stops it.

use super::wire::{self, Frame, WireError, MAX_FRAME};
use super::{BridgeConfig, Site};
use crate::clock::now_ns;
use crate::control::{FromNode, Heartbeat, ToNode};
use crate::integrity::{SeqVerdict, StreamIntegrity};
use crate::ipc::{create_node, request_stop, stop_requested, Inbox, Outbox, ServiceNames, SERVICE_ROOT};
use crate::latency::LatencyHist;
use crate::messages::{Command, Sample, Schedule};
use crate::summary::{BridgeReport, BridgeStream};
use iceoryx2::prelude::ZeroCopySend;
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::io::{BufRead, Write};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Why a bridge could not run.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// Its config could not be read.
    #[error("bridge config {path}: {why}")]
    Config {
        /// The file.
        path: String,
        /// Why.
        why: String,
    },
    /// Zenoh refused something.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A local iceoryx2 port failed.
    #[error(transparent)]
    Ipc(#[from] crate::ipc::IpcError),
    /// The other site did not appear in time.
    #[error("no {0} on the other site after {1} s")]
    Handshake(&'static str, u64),
    /// The report could not be written.
    #[error("writing the bridge report: {0}")]
    Report(#[from] std::io::Error),
}

fn zerr(e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Zenoh(e.to_string())
}

/// How long to wait for the other site's Zenoh subscribers.
const HANDSHAKE_S: u64 = 30;
/// Received-message buffer per stream: the newest four, as iceoryx2's
/// subscribers keep (older ones are stale for a 2 ms loop).
const RING: usize = 4;
/// How often a blocked thread looks at the stop flag.
const POLL: Duration = Duration::from_millis(50);

/// A message the bridge forwards.
trait Forwarded: Debug + ZeroCopySend + Default + Copy + Send + 'static {
    /// Its service (and Zenoh key) name.
    const STREAM: &'static str;
    /// Its `network` latency histogram's name.
    const HOP: &'static str;
    fn encode(&self, bridge_sent_ns: u64, buf: &mut [u8; MAX_FRAME]) -> usize;
    fn decode(frame: &Frame, into: &mut Self) -> Result<(), WireError>;
    /// Copy into a loaned message.
    fn copy_to(&self, out: &mut Self) {
        *out = *self;
    }
}

impl Forwarded for Sample {
    const STREAM: &'static str = "sample";
    const HOP: &'static str = "network_sample";
    fn encode(&self, t: u64, buf: &mut [u8; MAX_FRAME]) -> usize {
        wire::encode_sample(self, t, buf)
    }
    fn decode(frame: &Frame, into: &mut Self) -> Result<(), WireError> {
        *into = frame.sample()?;
        Ok(())
    }
}

impl Forwarded for Command {
    const STREAM: &'static str = "command";
    const HOP: &'static str = "network_command";
    fn encode(&self, t: u64, buf: &mut [u8; MAX_FRAME]) -> usize {
        wire::encode_command(self, t, buf)
    }
    fn decode(frame: &Frame, into: &mut Self) -> Result<(), WireError> {
        frame.command_into(into)
    }
    fn copy_to(&self, out: &mut Self) {
        out.copy_valid_from(self);
    }
}

impl Forwarded for Schedule {
    const STREAM: &'static str = "schedule";
    const HOP: &'static str = "network_schedule";
    fn encode(&self, t: u64, buf: &mut [u8; MAX_FRAME]) -> usize {
        wire::encode_schedule(self, t, buf)
    }
    fn decode(frame: &Frame, into: &mut Self) -> Result<(), WireError> {
        *into = frame.schedule()?;
        Ok(())
    }
}

/// What one forwarding thread did.
struct StreamResult {
    stream: &'static str,
    counts: BridgeStream,
    network: Option<LatencyHist>,
}

/// Local ports open, per thread (the READY condition's local half).
type Opened = Arc<AtomicUsize>;

fn local_node(
    stream: &str,
    local_run_id: &str,
) -> Result<iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>, BridgeError> {
    // The `-<local run id>` suffix lets the run's leak checks find it.
    Ok(create_node(&format!("selftrig-bridge-{stream}-{local_run_id}")).map_err(crate::ipc::IpcError::from)?)
}

/// iceoryx2 -> Zenoh.
fn uplink<T: Forwarded>(
    publisher: Publisher<'static>,
    cfg: &BridgeConfig,
    opened: &Opened,
) -> Result<StreamResult, BridgeError> {
    let node = local_node(T::STREAM, &cfg.local_run_id)?;
    let names = ServiceNames::new(&cfg.local_run_id);
    let mut inbox = Inbox::<T>::open(&node, &names, T::STREAM, cfg.wait).map_err(crate::ipc::IpcError::from)?;
    opened.fetch_add(1, Ordering::AcqRel);
    let mut buf = [0u8; MAX_FRAME];
    let mut counts = BridgeStream::default();
    while !stop_requested() {
        let Some(m) = inbox.next(POLL).map_err(crate::ipc::IpcError::from)? else {
            continue;
        };
        let n = m.encode(now_ns(), &mut buf);
        match publisher.put(&buf[..n]).wait() {
            Ok(()) => {
                counts.frames += 1;
                counts.frame_bytes += n as u64;
            }
            Err(_) => counts.send_errors += 1,
        }
    }
    Ok(StreamResult {
        stream: T::STREAM,
        counts,
        network: None,
    })
}

/// Zenoh -> iceoryx2.
fn downlink<T: Forwarded>(
    subscriber: Subscriber<RingChannelHandler<zenoh::sample::Sample>>,
    cfg: &BridgeConfig,
    opened: &Opened,
) -> Result<StreamResult, BridgeError> {
    let node = local_node(T::STREAM, &cfg.local_run_id)?;
    let names = ServiceNames::new(&cfg.local_run_id);
    let mut outbox = Outbox::<T>::open(&node, &names, T::STREAM, cfg.wait).map_err(crate::ipc::IpcError::from)?;
    opened.fetch_add(1, Ordering::AcqRel);
    // Allocated once: a Command is 3 KB.
    let mut scratch = Box::<T>::default();
    let mut integrity = StreamIntegrity::default();
    let mut network = LatencyHist::new(T::HOP);
    let mut counts = BridgeStream::default();
    while !stop_requested() {
        let Some(z) = subscriber.recv_timeout(POLL).map_err(zerr)? else {
            continue;
        };
        let at = now_ns();
        let bytes = z.payload().to_bytes();
        let frame = match wire::parse(&bytes).and_then(|f| T::decode(&f, &mut scratch).map(|()| f)) {
            Ok(f) => f,
            Err(_) => {
                counts.decode_errors += 1;
                continue;
            }
        };
        counts.frames += 1;
        counts.frame_bytes += bytes.len() as u64;
        network.record_between(frame.bridge_sent_ns, at);
        // Counted, not filtered: the receiving node checks sequence and
        // content itself, as it would without the link.
        let fresh = matches!(integrity.check(frame.epoch, frame.seq), SeqVerdict::Fresh { .. });
        integrity.consume(frame.epoch, frame.seq, fresh);
        if outbox.send(|m| scratch.copy_to(m)).is_err() {
            counts.send_errors += 1;
        }
    }
    counts.integrity = Some(integrity);
    Ok(StreamResult {
        stream: T::STREAM,
        counts,
        network: Some(network),
    })
}

fn open_session(cfg: &BridgeConfig) -> Result<zenoh::Session, BridgeError> {
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        // Only the configured endpoints: no discovery traffic on the link.
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("listen/endpoints", json(&cfg.listen)),
        ("connect/endpoints", json(&cfg.connect)),
        // A restarted vehicle bridge is found again within ~0.1-0.5 s
        // (Zenoh's default retry starts at 1 s and grows to 4 s: a vehicle
        // in failsafe for seconds).
        (
            "connect/retry",
            "{ period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2 }".into(),
        ),
        (
            "listen/retry",
            "{ period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2 }".into(),
        ),
    ] {
        c.insert_json5(key, &value).map_err(zerr)?;
    }
    zenoh::open(c).wait().map_err(zerr)
}

fn publisher(session: &zenoh::Session, key: String) -> Result<Publisher<'static>, BridgeError> {
    session
        .declare_publisher(key)
        // A late sample or command is worth less than the next one: drop
        // under congestion instead of blocking the bridge, never batch.
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .map_err(zerr)
}

fn subscriber(
    session: &zenoh::Session,
    key: String,
) -> Result<Subscriber<RingChannelHandler<zenoh::sample::Sample>>, BridgeError> {
    session
        .declare_subscriber(key)
        .with(RingChannel::new(RING))
        .wait()
        .map_err(zerr)
}

fn spawn_stop_reader() {
    std::thread::spawn(|| {
        for line in std::io::stdin().lock().lines() {
            match line.map(|l| ToNode::parse(&l)) {
                Ok(Ok(ToNode::Stop)) | Err(_) => break,
                // START and fault lines do not concern a bridge.
                Ok(_) => {}
            }
        }
        request_stop();
    });
}

fn say(msg: FromNode) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{msg}").and_then(|_| out.flush());
}

/// Entry point of `selftrig node bridge --config FILE`.
pub fn bridge_main(config_path: &Path) -> Result<(), BridgeError> {
    crate::ipc::install_stop_handlers();
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag on this process.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) };
    let cfg_err = |why: String| BridgeError::Config {
        path: config_path.display().to_string(),
        why,
    };
    let text = std::fs::read_to_string(config_path).map_err(|e| cfg_err(e.to_string()))?;
    let cfg: BridgeConfig = serde_json::from_str(&text).map_err(|e| cfg_err(e.to_string()))?;
    spawn_stop_reader();
    let session = open_session(&cfg)?;
    let key = |stream: &str| format!("{SERVICE_ROOT}/{}/{stream}", cfg.run_id);
    // Subscribers first, so the other site's publishers can match them
    // while this one waits for its own to match.
    let (ups, downs): (&[&str], &[&str]) = match cfg.site {
        Site::Vehicle => (&["sample"], &["command", "schedule"]),
        Site::Ground => (&["command", "schedule"], &["sample"]),
    };
    let mut subs = BTreeMap::new();
    for s in downs {
        subs.insert(*s, subscriber(&session, key(s))?);
    }
    let mut pubs = BTreeMap::new();
    for s in ups {
        pubs.insert(*s, publisher(&session, key(s))?);
    }
    let until = now_ns() + HANDSHAKE_S * 1_000_000_000;
    for p in pubs.values() {
        while !p.matching_status().wait().map_err(zerr)?.matching() {
            if stop_requested() {
                return Ok(());
            }
            if now_ns() > until {
                return Err(BridgeError::Handshake("subscriber", HANDSHAKE_S));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let opened: Opened = Arc::new(AtomicUsize::new(0));
    let threads: Vec<_> = pubs
        .into_iter()
        .map(|(s, p)| {
            let (cfg, opened) = (cfg.clone(), opened.clone());
            std::thread::spawn(move || match s {
                "command" => uplink::<Command>(p, &cfg, &opened),
                "schedule" => uplink::<Schedule>(p, &cfg, &opened),
                _ => uplink::<Sample>(p, &cfg, &opened),
            })
        })
        .chain(subs.into_iter().map(|(s, sub)| {
            let (cfg, opened) = (cfg.clone(), opened.clone());
            std::thread::spawn(move || match s {
                "command" => downlink::<Command>(sub, &cfg, &opened),
                "schedule" => downlink::<Schedule>(sub, &cfg, &opened),
                _ => downlink::<Sample>(sub, &cfg, &opened),
            })
        }))
        .collect();
    let n = threads.len();
    while opened.load(Ordering::Acquire) < n && !stop_requested() && !threads.iter().any(|t| t.is_finished()) {
        std::thread::sleep(Duration::from_millis(1));
    }
    if opened.load(Ordering::Acquire) == n {
        say(FromNode::Ready);
    }
    let mut beat = 0;
    while !stop_requested() && !threads.iter().any(|t| t.is_finished()) {
        beat += 1;
        say(FromNode::Heartbeat(Heartbeat {
            progress: beat,
            ..Heartbeat::default()
        }));
        std::thread::sleep(Duration::from_millis(250));
    }
    // One thread failing stops the others.
    request_stop();
    let mut report = BridgeReport {
        site: cfg.site.name().to_string(),
        ..BridgeReport::default()
    };
    let mut first_error = None;
    for t in threads {
        match t.join().expect("a bridge thread panicked") {
            Ok(r) => {
                if let Some(h) = r.network {
                    report.network_ns.insert(h.name.to_string(), h.percentiles());
                }
                report.streams.insert(r.stream.to_string(), r.counts);
            }
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    report.cpu_s = crate::clock::process_usage().cpu_s;
    crate::rundir::write_json(&cfg.out_dir.join(format!("bridge-{}.json", cfg.site.name())), &report)?;
    drop(session);
    match first_error {
        Some(e) => Err(e),
        None => {
            say(FromNode::Done);
            Ok(())
        }
    }
}
