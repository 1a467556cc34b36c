//! The bridge process of one site (`selftrig node bridge --config FILE`):
//! a local iceoryx2 subscriber or publisher per forwarded stream on one
//! side, a Zenoh publisher or subscriber on the other.
//!
//! | site    | iceoryx2 -> Zenoh | Zenoh -> iceoryx2     |
//! |---------|-------------------|-----------------------|
//! | vehicle | `sample`          | `command` (it carries the sampler's next read) |
//! | ground  | `command`         | `sample`              |
//!
//! Every frame is authenticated with the pairing's session key
//! ([`super::auth`]); a frame that fails its tag, or is not fresh, is
//! counted and dropped before iceoryx2. The streams start only once the
//! two bridges have paired ([`super::handshake`]): the ground's hello,
//! sealed with the link key, is its "ready", never Zenoh's matching status.
//!
//! One plain thread per stream, for every loop of the graph, owning its
//! iceoryx2 ports (its own iceoryx2 node); Zenoh is used through its
//! blocking `Wait` API, so the bridge needs no async runtime of its own
//! (Zenoh runs its own threads). The uplink wakes on the stream's doorbell
//! (`<stream>.ready`, rung once for the loops a node served in one wake-up)
//! and forwards what each loop's subscriber holds, each loop on its own
//! Zenoh key; the downlink subscribes to the stream of every loop at once
//! (`selftrig/<run-id>/*/<stream>`), tells the loop by the key, checks the
//! frame with that loop's key ([`LinkKey::of_loop`]) and window, publishes
//! into the loop's service and rings the doorbell. A single loop's doorbell
//! is its own `.ready` event and its key the session's.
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
//! Control plane as for every node: `READY` once paired and every local
//! port is open, heartbeats every 250 ms, the report `DIR/bridge-<site>.json`,
//! then `DONE`; a `STOP` line or a closed stdin stops it.

use super::auth::{self, LinkKey, Nonce, ReplayWindow};
use super::handshake::{GroundEnd, VehicleEnd};
use super::remote::{ClockOffset, Control};
use super::wire::{self, Frame, PutAt, WireError, MAX_FRAME};
use super::{BridgeConfig, Site};
use crate::clock::now_ns;
use crate::control::{say, FromNode, Heartbeat, ToNode};
use crate::integrity::{SeqVerdict, StreamIntegrity};
use crate::ipc::{create_node, request_stop, stop_requested, Doorbell, Outbox, ServiceNames, Subscription, Wake};
use crate::latency::LatencyHist;
use crate::messages::{Command, Sample};
use crate::summary::{BridgeReport, BridgeStream};
use iceoryx2::prelude::ZeroCopySend;
use std::fmt::Debug;
use std::io::BufRead;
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
    /// The link key is missing, unusable, or not the other site's.
    #[error("{0}")]
    Key(String),
    /// The vehicle is paired with another ground.
    #[error("the vehicle refused this ground: it is paired with another ground (the run goes on there)")]
    Refused,
}

pub(super) fn zerr(e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Zenoh(e.to_string())
}

/// How long to wait for the other site's Zenoh subscribers.
const HANDSHAKE_S: u64 = 30;
/// Received-frame buffer per stream. Deeper than a node's (4): every frame
/// that arrives must be seen to be checked and counted, and a burst (an
/// attacker's copies beside each genuine frame) must not push frames out
/// unseen; a genuine frame that waited too long is refused by the
/// receiving node's own staleness rules.
const RING: usize = 32;
/// How often a blocked thread looks at the stop flag.
const POLL: Duration = Duration::from_millis(50);

/// A message the bridge forwards.
trait Forwarded: Debug + ZeroCopySend + crate::messages::Plain + Default + Send + 'static {
    /// Its service (and Zenoh key) name.
    const STREAM: &'static str;
    /// Its `network` latency histogram's name.
    const HOP: &'static str;
    fn encode(&self, at: PutAt, key: &LinkKey, buf: &mut [u8; MAX_FRAME]) -> Result<usize, WireError>;
    /// `at_ns`: the frame's put in this machine's clock.
    fn decode(frame: &Frame, at_ns: u64, into: &mut Self) -> Result<(), WireError>;
    /// Copy into a loaned message.
    fn copy_to(&self, out: &mut Self) {
        *out = *self;
    }
}

impl Forwarded for Sample {
    const STREAM: &'static str = "sample";
    const HOP: &'static str = "network_sample";
    fn encode(&self, at: PutAt, key: &LinkKey, buf: &mut [u8; MAX_FRAME]) -> Result<usize, WireError> {
        wire::encode_sample(self, at, key, buf)
    }
    fn decode(frame: &Frame, at_ns: u64, into: &mut Self) -> Result<(), WireError> {
        *into = frame.sample(at_ns)?;
        Ok(())
    }
}

impl Forwarded for Command {
    const STREAM: &'static str = "command";
    const HOP: &'static str = "network_command";
    fn encode(&self, at: PutAt, key: &LinkKey, buf: &mut [u8; MAX_FRAME]) -> Result<usize, WireError> {
        wire::encode_command(self, at, key, buf)
    }
    fn decode(frame: &Frame, at_ns: u64, into: &mut Self) -> Result<(), WireError> {
        frame.command_into(at_ns, into)
    }
    fn copy_to(&self, out: &mut Self) {
        out.copy_valid_from(self);
    }
}

/// What one forwarding thread did (one stream, every loop).
struct StreamResult {
    stream: &'static str,
    counts: BridgeStream,
    network: Option<LatencyHist>,
}

/// Local ports open, per thread (the READY condition's local half).
type Opened = Arc<AtomicUsize>;

fn ipc_err(e: impl Into<crate::ipc::IpcError>) -> BridgeError {
    BridgeError::Ipc(e.into())
}

fn local_node(
    stream: &str,
    local_run_id: &str,
) -> Result<iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>, BridgeError> {
    // The `-<local run id>` suffix lets the run's leak checks find it.
    create_node(&format!("selftrig-bridge-{stream}-{local_run_id}")).map_err(ipc_err)
}

/// This site's iceoryx2 names of loop `lane`.
fn local_names(cfg: &BridgeConfig, lane: usize) -> ServiceNames {
    ServiceNames::of_loop(&cfg.local_run_id, &cfg.loops, lane)
}

/// The Zenoh key of loop `lane`'s `stream`: the run's service names without
/// the site suffix (both sites use the same keys).
fn zenoh_key(cfg: &BridgeConfig, lane: usize, stream: &str) -> String {
    format!(
        "{}/{stream}",
        ServiceNames::of_loop(&cfg.run_id, &cfg.loops, lane).prefix()
    )
}

/// The key expression of `stream` in every loop (a single loop's own key).
fn zenoh_keys_of_every_loop(cfg: &BridgeConfig, stream: &str) -> String {
    if cfg.loops.is_single() {
        zenoh_key(cfg, 0, stream)
    } else {
        format!("{}/*/{stream}", ServiceNames::new(&cfg.run_id).prefix())
    }
}

/// Which loop a received frame's Zenoh key names: the number after
/// `loop`, kept only if the whole key is that loop's (`keys[i]`).
fn lane_of(keys: &[String], key: &str) -> Option<usize> {
    if let [only] = keys {
        return (only == key).then_some(0);
    }
    let (head, _) = key.rsplit_once('/')?;
    let (_, name) = head.rsplit_once('/')?;
    let i: usize = name.strip_prefix("loop")?.parse().ok()?;
    (keys.get(i)? == key).then_some(i)
}

/// Each loop's frame key: a single loop's frames use the session key, a
/// loop of several its own ([`LinkKey::of_loop`]).
fn frame_keys(session: &LinkKey, loops: &crate::loops::LoopSpec) -> Vec<LinkKey> {
    if loops.is_single() {
        vec![session.clone()]
    } else {
        (0..loops.count()).map(|i| session.of_loop(i as u32)).collect()
    }
}

/// iceoryx2 -> Zenoh, every loop's `T` on its own key (`publishers[lane]`).
/// Frames are stamped in the vehicle's clock; the payload's stamps travel
/// as ages, clock-free.
fn uplink<T: Forwarded + Copy>(
    publishers: Vec<Publisher<'static>>,
    cfg: &BridgeConfig,
    opened: &Opened,
    clock: ClockOffset,
    keys: &[LinkKey],
) -> Result<StreamResult, BridgeError> {
    let node = local_node(T::STREAM, &cfg.local_run_id)?;
    let mut subs = (0..cfg.loops.count())
        .map(|lane| Subscription::<T>::open(&node, &local_names(cfg, lane), T::STREAM))
        .collect::<Result<Vec<_>, _>>()
        .map_err(ipc_err)?;
    let mut bell = Wake::of_stream(&node, &cfg.local_run_id, T::STREAM).map_err(ipc_err)?;
    opened.fetch_add(1, Ordering::AcqRel);
    let mut buf = [0u8; MAX_FRAME];
    let mut counts = BridgeStream::default();
    while !stop_requested() {
        // Every loop, woken or timed out, whatever the rolls say: a sampler
        // that spins (`--wait busy`) rings for nobody.
        bell.timed_wait(POLL).map_err(ipc_err)?;
        for ((sub, publisher), key) in subs.iter_mut().zip(&publishers).zip(keys) {
            while let Some(m) = sub.try_next().map_err(ipc_err)? {
                let now = now_ns();
                let at = PutAt {
                    local_ns: now,
                    wire_ns: clock.to_remote(now),
                };
                let Ok(n) = m.encode(at, key, &mut buf) else {
                    // A field past the wire's range: not sent, counted.
                    counts.send_errors += 1;
                    continue;
                };
                match publisher.put(&buf[..n]).wait() {
                    Ok(()) => {
                        counts.frames += 1;
                        counts.frame_bytes += n as u64;
                    }
                    Err(_) => counts.send_errors += 1,
                }
            }
        }
    }
    Ok(StreamResult {
        stream: T::STREAM,
        counts,
        network: None,
    })
}

/// Say once per stream why frames of another version are refused.
fn warn_version(e: &WireError, warned: &mut bool, stream: &str) {
    if let (WireError::Version(_), false) = (e, *warned) {
        *warned = true;
        eprintln!("warning: {stream}: refused a {e}");
    }
}

/// What a downlink keeps per loop.
struct DownLane<T: Forwarded> {
    outbox: Outbox<T>,
    integrity: StreamIntegrity,
    window: ReplayWindow,
}

/// Zenoh -> iceoryx2, the frames of every loop's `T`. Stamps arrive in this
/// machine's clock. Only frames whose tag verifies with their loop's key
/// and that are fresh in their loop's window reach that loop's publisher.
fn downlink<T: Forwarded>(
    subscriber: Subscriber<RingChannelHandler<zenoh::sample::Sample>>,
    cfg: &BridgeConfig,
    opened: &Opened,
    clock: ClockOffset,
    keys: &[LinkKey],
) -> Result<StreamResult, BridgeError> {
    let node = local_node(T::STREAM, &cfg.local_run_id)?;
    let mut lanes = (0..cfg.loops.count())
        .map(|lane| {
            Outbox::<T>::open_unnotified(&node, &local_names(cfg, lane), T::STREAM).map(|outbox| DownLane {
                outbox,
                integrity: StreamIntegrity::default(),
                window: ReplayWindow::default(),
            })
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(ipc_err)?;
    let mut bell = Doorbell::of_stream(&node, &cfg.local_run_id, T::STREAM).map_err(ipc_err)?;
    let zenoh_keys: Vec<String> = (0..cfg.loops.count()).map(|l| zenoh_key(cfg, l, T::STREAM)).collect();
    opened.fetch_add(1, Ordering::AcqRel);
    // Allocated once: a Command is 3 KB.
    let mut scratch = Box::<T>::default();
    let mut network = LatencyHist::new(T::HOP);
    let mut counts = BridgeStream::default();
    let mut warned = false;
    let clock_error_ns = clock.rtt_ns / 2;
    while !stop_requested() {
        let Some(z) = subscriber.recv_timeout(POLL).map_err(zerr)? else {
            continue;
        };
        let at = now_ns();
        let Some(lane) = lane_of(&zenoh_keys, z.key_expr().as_str()) else {
            // Not a loop of this run (the subscription's `*` matches any).
            counts.decode_errors += 1;
            continue;
        };
        let l = &mut lanes[lane];
        let bytes = z.payload().to_bytes();
        let frame = match wire::parse(&bytes, &keys[lane]) {
            Ok(f) => f,
            Err(WireError::Auth) => {
                counts.auth_failures += 1;
                continue;
            }
            Err(e) => {
                warn_version(&e, &mut warned, T::STREAM);
                counts.decode_errors += 1;
                continue;
            }
        };
        let sent = clock.to_local(frame.sent_ns);
        if !auth::in_time(sent, at, clock_error_ns) || !l.window.accept(frame.epoch, frame.seq) {
            counts.replays += 1;
            continue;
        }
        if T::decode(&frame, sent, &mut scratch).is_err() {
            counts.decode_errors += 1;
            continue;
        }
        counts.frames += 1;
        counts.frame_bytes += bytes.len() as u64;
        network.record_between(sent, at);
        // Counted, not filtered: the receiving node checks sequence and
        // content itself, as it would without the link.
        let fresh = matches!(l.integrity.check(frame.epoch, frame.seq), SeqVerdict::Fresh { .. });
        l.integrity.consume(frame.epoch, frame.seq, fresh);
        if l.outbox.send(|m| scratch.copy_to(m)).is_err() || bell.published(lane).and_then(|()| bell.flush()).is_err() {
            counts.send_errors += 1;
        }
    }
    let mut integrity = StreamIntegrity::default();
    for l in &lanes {
        integrity += l.integrity;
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

/// `loops`: how many loops' frames the key expression matches (the ring
/// holds [`RING`] per loop).
fn subscriber(
    session: &zenoh::Session,
    key: String,
    loops: usize,
) -> Result<Subscriber<RingChannelHandler<zenoh::sample::Sample>>, BridgeError> {
    session
        .declare_subscriber(key)
        .with(RingChannel::new(RING * loops))
        .wait()
        .map_err(zerr)
}

/// Launcher lines other than a stop, for the main thread; a `STOP` or a
/// closed stdin stops the bridge.
fn spawn_stop_reader() -> std::sync::mpsc::Receiver<ToNode> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            match line.map(|l| ToNode::parse(&l)) {
                Ok(Ok(ToNode::Stop)) | Err(_) => break,
                Ok(Ok(msg)) => {
                    let _ = tx.send(msg);
                }
                // Not a control line: ignored, as every node does.
                Ok(Err(_)) => {}
            }
        }
        request_stop();
    });
    rx
}

/// This bridge's part in the pairing.
enum Peer {
    Vehicle(VehicleEnd),
    Ground(GroundEnd),
}

/// What a forwarding thread does: one stream, every loop, one way.
enum Job {
    /// Each loop's publisher, in loop order.
    Up(&'static str, Vec<Publisher<'static>>),
    Down(&'static str, Subscriber<RingChannelHandler<zenoh::sample::Sample>>),
}

/// Spawn the thread of one stream; `session` is the pairing's key, from
/// which each loop's frame key is derived.
fn forward(
    job: Job,
    cfg: &BridgeConfig,
    opened: &Opened,
    clock: ClockOffset,
    session: &LinkKey,
) -> std::thread::JoinHandle<Result<StreamResult, BridgeError>> {
    let keys = frame_keys(session, &cfg.loops);
    let (cfg, opened) = (cfg.clone(), opened.clone());
    std::thread::spawn(move || match job {
        Job::Up("command", p) => uplink::<Command>(p, &cfg, &opened, clock, &keys),
        Job::Up(_, p) => uplink::<Sample>(p, &cfg, &opened, clock, &keys),
        Job::Down("command", sub) => downlink::<Command>(sub, &cfg, &opened, clock, &keys),
        Job::Down(_, sub) => downlink::<Sample>(sub, &cfg, &opened, clock, &keys),
    })
}

/// A nonce of the config, hex.
fn nonce(hex: &Option<String>, what: &str) -> Result<Option<Nonce>, BridgeError> {
    hex.as_deref()
        .map(|h| {
            auth::nonce_from_hex(h)
                .ok_or_else(|| BridgeError::Zenoh(format!("the {what} nonce {h:?} is not 16 bytes of hex")))
        })
        .transpose()
}

/// The ground a restarted vehicle bridge had paired with.
fn paired_before(dir: &Path) -> Option<Nonce> {
    let text = std::fs::read_to_string(dir.join(super::PAIRING_FILE)).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    auth::nonce_from_hex(v["ground"].as_str()?)
}

/// Wait until `n` local ports are open, a thread ended, or a stop.
fn await_opened(
    opened: &Opened,
    n: usize,
    threads: &[std::thread::JoinHandle<Result<StreamResult, BridgeError>>],
) -> bool {
    while opened.load(Ordering::Acquire) < n && !stop_requested() && !threads.iter().any(|t| t.is_finished()) {
        std::thread::sleep(Duration::from_millis(1));
    }
    opened.load(Ordering::Acquire) == n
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
    let mut cfg: BridgeConfig = serde_json::from_str(&text).map_err(|e| cfg_err(e.to_string()))?;
    let key = LinkKey::load(&cfg.key_file).map_err(|e| BridgeError::Key(e.to_string()))?;
    let lines = spawn_stop_reader();
    let session = open_session(&cfg)?;
    let wait_s = cfg.remote.as_ref().map_or(HANDSHAKE_S as f64, |r| r.wait_s);
    let ground_nonce = nonce(&cfg.ground_nonce, "ground")?;
    let (peer, clock) = match cfg.site {
        Site::Vehicle => {
            let vehicle = nonce(&cfg.vehicle_nonce, "vehicle")?
                .ok_or_else(|| cfg_err("a vehicle bridge needs its nonce".into()))?;
            let offer = match &cfg.remote {
                None => None,
                Some(r) => Some(
                    r.offer
                        .as_ref()
                        .ok_or_else(|| cfg_err("a two-machine vehicle bridge needs its offer".into()))?,
                ),
            };
            let known = ground_nonce.or_else(|| paired_before(&cfg.out_dir));
            let end = VehicleEnd::serve(&session, &cfg, &key, vehicle, known, offer)?;
            (Peer::Vehicle(end), ClockOffset::SAME_CLOCK)
        }
        Site::Ground => {
            let ground = ground_nonce.ok_or_else(|| cfg_err("a ground bridge needs its nonce".into()))?;
            let (vehicle, clock) = match &cfg.remote {
                None => (
                    nonce(&cfg.vehicle_nonce, "vehicle")?
                        .ok_or_else(|| cfg_err("a ground bridge needs the vehicle's nonce".into()))?,
                    ClockOffset::SAME_CLOCK,
                ),
                Some(_) => {
                    let j = super::handshake::join(&session, &key, wait_s)?;
                    cfg.run_id = j.offer.run_id.clone();
                    cfg.local_run_id = Site::Ground.local_run_id(&j.offer.run_id);
                    cfg.wait = j.offer.config.wait;
                    cfg.loops = j.offer.config.loops;
                    crate::rundir::write_json(&cfg.out_dir.join(super::OFFER_FILE), &j.offer)?;
                    (j.vehicle, j.clock)
                }
            };
            let end = GroundEnd::listen(&session, &key, &cfg.run_id, &vehicle, &ground, clock)?;
            (Peer::Ground(end), clock)
        }
    };
    // Subscribers first. A two-machine ground asks for samples only once
    // its controller is ready (GRAPH-READY), then says hello: the vehicle
    // pairs, is ready, and its run starts.
    let remote_ground = matches!(peer, Peer::Ground(_)) && cfg.remote.is_some();
    let (ups, downs, later): (&[&'static str], &[&'static str], &[&'static str]) = match (cfg.site, remote_ground) {
        (Site::Vehicle, _) => (&["sample"], &["command"], &[]),
        (Site::Ground, true) => (&["command"], &[], &["sample"]),
        (Site::Ground, false) => (&["command"], &["sample"], &[]),
    };
    let loops = cfg.loops.count();
    let mut jobs = Vec::new();
    for s in downs {
        jobs.push(Job::Down(
            s,
            subscriber(&session, zenoh_keys_of_every_loop(&cfg, s), loops)?,
        ));
    }
    for s in ups {
        let publishers = (0..loops)
            .map(|lane| publisher(&session, zenoh_key(&cfg, lane, s)))
            .collect::<Result<Vec<_>, _>>()?;
        jobs.push(Job::Up(s, publishers));
    }
    // The pairing: the streams run on its session key.
    let session_key = match &peer {
        Peer::Vehicle(v) => v.await_ground(wait_s)?,
        Peer::Ground(g) if !remote_ground => {
            g.pair(wait_s)?;
            g.session_key().clone()
        }
        Peer::Ground(g) => g.session_key().clone(),
    };
    let opened: Opened = Arc::new(AtomicUsize::new(0));
    let k = &session_key;
    let mut threads: Vec<_> = jobs
        .into_iter()
        .map(|job| forward(job, &cfg, &opened, clock, k))
        .collect();
    let mut n = threads.len();
    if await_opened(&opened, n, &threads) {
        say(&FromNode::Ready);
    }
    let mut waiting_for_graph = !later.is_empty();
    let mut beat = 0;
    let mut next_beat = now_ns();
    while !stop_requested() && !threads.iter().any(|t| t.is_finished()) {
        if now_ns() >= next_beat {
            beat += 1;
            say(&FromNode::Heartbeat(Heartbeat {
                progress: beat,
                ..Heartbeat::default()
            }));
            next_beat += 250_000_000;
        }
        match lines.recv_timeout(Duration::from_millis(20)) {
            Ok(ToNode::GraphReady) if waiting_for_graph => {
                waiting_for_graph = false;
                for s in later {
                    let sub = subscriber(&session, zenoh_keys_of_every_loop(&cfg, s), loops)?;
                    threads.push(forward(Job::Down(s, sub), &cfg, &opened, clock, k));
                    n += 1;
                }
                await_opened(&opened, n, &threads);
                if let Peer::Ground(g) = &peer {
                    g.pair(wait_s)?;
                }
            }
            Ok(ToNode::Start { t0_ns, .. }) => {
                if let Peer::Vehicle(v) = &peer {
                    v.put(Control::Start { t0_ns })?;
                }
            }
            // Faults and START of other nodes do not concern a bridge.
            Ok(_) | Err(_) => {}
        }
    }
    // One thread failing stops the others.
    request_stop();
    let mut report = BridgeReport {
        site: cfg.site.name().to_string(),
        clock_offset: (clock != ClockOffset::SAME_CLOCK).then_some(clock),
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
    let report_path = super::bridge_report_path(&cfg.out_dir, cfg.site);
    match &peer {
        Peer::Vehicle(v) => {
            (report.refused_grounds, report.control_auth_failures) = v.refusals();
        }
        Peer::Ground(g) => report.control_auth_failures = g.auth_failures(),
    }
    match &peer {
        Peer::Vehicle(_) | Peer::Ground(_) if cfg.remote.is_none() => {}
        Peer::Vehicle(v) => {
            v.put(Control::End)?;
            if !v.await_report(Duration::from_secs_f64(wait_s)) {
                report.peer_failures.push(format!(
                    "the ground's controller report did not arrive within {wait_s} s"
                ));
            }
        }
        Peer::Ground(g) => {
            // Its own report crosses with the controller's (and is
            // written again below with what could not be sent).
            report.cpu_s = crate::clock::process_usage().cpu_s;
            crate::rundir::write_json(&report_path, &report)?;
            report.peer_failures = g.send_files(&cfg.out_dir, &cfg.loops);
        }
    }
    report.cpu_s = crate::clock::process_usage().cpu_s;
    crate::rundir::write_json(&report_path, &report)?;
    drop(session);
    match first_error {
        Some(e) => Err(e),
        None => {
            say(&FromNode::Done);
            Ok(())
        }
    }
}
