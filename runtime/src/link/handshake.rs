//! The Zenoh side of the handshake ([`super::remote`] has the contract):
//! pairing (every two-site run), and for two machines the offer, clock and
//! file exchange. The vehicle's end answers and pairs with the first ground
//! whose hello verifies; the ground's end asks, says hello, and turns the
//! vehicle's control messages into launcher lines. Control plane only:
//! nothing here runs per message of the graph's streams.

use super::auth::{self, LinkKey, Nonce};
use super::bridge::{zerr, BridgeError};
use super::remote::{self, purpose, ClockOffset, Control, Hello, CLOCK_PROBES, GROUND_FILES, OFFER_KEY, PROTOCOL};
use super::{BridgeConfig, Offer};
use crate::clock::now_ns;
use crate::control::{say, FromNode};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::pubsub::Subscriber;
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

/// How long one query waits for its answer.
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);
/// How long one file may take to cross (a slow link, a large samples.csv).
const FILE_TIMEOUT: Duration = Duration::from_secs(60);
/// How often an unanswered hello or ask is said again.
const REPEAT: Duration = Duration::from_millis(200);

/// What the vehicle knows of its pairing, shared with its callbacks.
#[derive(Default)]
struct Pairing {
    /// The paired ground's nonce and the session key.
    paired: Option<(Nonce, LinkKey)>,
    /// Grounds refused since (hex nonces, each once).
    refused: Vec<String>,
    /// Verified hellos of the paired ground (it is ready).
    hellos: u64,
}

/// The vehicle's end: its subscriber and queryables live as long as it does.
pub(super) struct VehicleEnd {
    session: Session,
    run_id: String,
    key: LinkKey,
    pairing: Arc<Mutex<Pairing>>,
    auth_failures: Arc<AtomicU64>,
    _hello: Subscriber<()>,
    _queryables: Vec<Queryable<()>>,
    /// The controller's report has arrived (the last of [`GROUND_FILES`]).
    report_arrived: Arc<AtomicBool>,
}

/// Seal a control message with the key its kind needs.
fn seal_control(c: &Control, link: &LinkKey, session: Option<&LinkKey>) -> Result<Vec<u8>, BridgeError> {
    let body = serde_json::to_vec(c).map_err(zerr)?;
    let key = if c.needs_session() {
        session.ok_or_else(|| BridgeError::Zenoh("a session message before pairing".into()))?
    } else {
        link
    };
    Ok(key.seal(purpose::CONTROL, &body))
}

fn put(session: &Session, key: &str, bytes: Vec<u8>) -> Result<(), BridgeError> {
    session.put(key, bytes).wait().map_err(zerr)
}

impl VehicleEnd {
    /// Listen for hellos (and, two machines, answer the offer, the clock
    /// probes and the ground's files). `vehicle` is this run's nonce;
    /// `known_ground` a ground already paired (both sites here, or this
    /// bridge restarted).
    pub(super) fn serve(
        session: &Session,
        cfg: &BridgeConfig,
        key: &LinkKey,
        vehicle: Nonce,
        known_ground: Option<Nonce>,
        offer: Option<&Offer>,
    ) -> Result<Self, BridgeError> {
        let pairing = Arc::new(Mutex::new(Pairing {
            paired: known_ground.map(|g| (g, key.session(&cfg.run_id, &vehicle, &g))),
            refused: Vec::new(),
            hellos: 0,
        }));
        let auth_failures = Arc::new(AtomicU64::new(0));
        let control_key = remote::key(&cfg.run_id, "control");
        let hello = {
            let (session2, key2, pairing2, fails) =
                (session.clone(), key.clone(), pairing.clone(), auth_failures.clone());
            let (run_id, dir) = (cfg.run_id.clone(), cfg.out_dir.clone());
            session
                .declare_subscriber(remote::key(&cfg.run_id, "hello"))
                .callback(move |s| {
                    let bytes = s.payload().to_bytes();
                    let hello = key2
                        .open(purpose::HELLO, &bytes)
                        .and_then(|b| serde_json::from_slice::<Hello>(b).ok())
                        .filter(|h| h.run_id == run_id)
                        .and_then(|h| auth::nonce_from_hex(&h.ground));
                    let Some(ground) = hello else {
                        fails.fetch_add(1, Ordering::Relaxed);
                        eprintln!("warning: ignored a hello that does not verify with the link key (another key, or forged)");
                        return;
                    };
                    let answer = {
                        let mut p = pairing2.lock().expect("pairing lock");
                        match &p.paired {
                            None => {
                                let s = key2.session(&run_id, &vehicle, &ground);
                                p.paired = Some((ground, s));
                                p.hellos += 1;
                                let _ = crate::rundir::write_json(
                                    &dir.join(super::PAIRING_FILE),
                                    &serde_json::json!({ "ground": auth::to_hex(&ground) }),
                                );
                                eprintln!("paired with ground {}", auth::to_hex(&ground));
                                Control::Paired {
                                    ground: auth::to_hex(&ground),
                                }
                            }
                            Some((g, _)) if *g == ground => {
                                p.hellos += 1;
                                Control::Paired {
                                    ground: auth::to_hex(&ground),
                                }
                            }
                            Some((g, _)) => {
                                let h = auth::to_hex(&ground);
                                if !p.refused.contains(&h) {
                                    eprintln!(
                                        "warning: refused a second ground ({h}): this run is paired with {}; the run goes on",
                                        auth::to_hex(g)
                                    );
                                    p.refused.push(h.clone());
                                }
                                Control::Refused { ground: h }
                            }
                        }
                    };
                    let session_key = pairing2.lock().expect("pairing lock").paired.as_ref().map(|(_, s)| s.clone());
                    if let Ok(bytes) = seal_control(&answer, &key2, session_key.as_ref()) {
                        let _ = put(&session2, &control_key, bytes);
                    }
                })
                .wait()
                .map_err(zerr)?
        };
        let report_arrived = Arc::new(AtomicBool::new(false));
        let mut queryables = Vec::new();
        if let Some(offer) = offer {
            let text = serde_json::to_vec(offer).map_err(zerr)?;
            let k = key.clone();
            queryables.push(
                session
                    .declare_queryable(OFFER_KEY)
                    .callback(move |q| {
                        let challenge = q.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
                        let sealed = k.seal(&format!("{} {}", purpose::OFFER, auth::to_hex(&challenge)), &text);
                        let _ = q.reply(OFFER_KEY, sealed).wait();
                    })
                    .wait()
                    .map_err(zerr)?,
            );
            let clock_key = remote::key(&cfg.run_id, "clock");
            let (k, ck) = (key.clone(), clock_key.clone());
            queryables.push(
                session
                    .declare_queryable(&clock_key)
                    .callback(move |q| {
                        let challenge = q.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
                        let t = now_ns().to_le_bytes();
                        let sealed = k.seal(&format!("{} {}", purpose::CLOCK, auth::to_hex(&challenge)), &t);
                        let _ = q.reply(&ck, sealed).wait();
                    })
                    .wait()
                    .map_err(zerr)?,
            );
            let (arrived, dir, p, fails, loops) = (
                report_arrived.clone(),
                cfg.out_dir.clone(),
                pairing.clone(),
                auth_failures.clone(),
                cfg.loops,
            );
            queryables.push(
                session
                    .declare_queryable(remote::key(&cfg.run_id, "file/*"))
                    .callback(move |q| {
                        let name = q.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_string();
                        let session_key = p.lock().expect("pairing lock").paired.as_ref().map(|(_, s)| s.clone());
                        let sealed = q.payload().map(|p| p.to_bytes().to_vec());
                        let body = match (&session_key, &sealed) {
                            (Some(s), Some(b)) => s.open(&format!("{} {name}", purpose::FILE), b).map(<[u8]>::to_vec),
                            _ => None,
                        };
                        if body.is_none() {
                            fails.fetch_add(1, Ordering::Relaxed);
                        }
                        let stored = match body {
                            Some(b) => store_file(&dir, &loops, &name, b),
                            None => Err("its tag does not verify with the session key".to_string()),
                        };
                        let answer = match &stored {
                            Ok(()) => "stored".to_string(),
                            Err(e) => format!("refused: {e}"),
                        };
                        let _ = q.reply(q.key_expr().clone(), answer).wait();
                        if stored.is_ok() && name == GROUND_FILES[GROUND_FILES.len() - 1] {
                            arrived.store(true, Ordering::Release);
                        }
                    })
                    .wait()
                    .map_err(zerr)?,
            );
        }
        Ok(Self {
            session: session.clone(),
            run_id: cfg.run_id.clone(),
            key: key.clone(),
            pairing,
            auth_failures,
            _hello: hello,
            _queryables: queryables,
            report_arrived,
        })
    }

    /// Wait, at most `wait_s`, for a ground's verified hello (asking for
    /// one every [`REPEAT`]); the session key of the pairing. A ground
    /// already paired (a restart) still has to say hello: it is ready.
    pub(super) fn await_ground(&self, wait_s: f64) -> Result<LinkKey, BridgeError> {
        let until = now_ns() + (wait_s * 1e9) as u64;
        loop {
            if crate::ipc::stop_requested() {
                return Err(BridgeError::Handshake("ground (stopped)", 0));
            }
            {
                let p = self.pairing.lock().expect("pairing lock");
                if let (Some((_, s)), true) = (&p.paired, p.hellos > 0) {
                    return Ok(s.clone());
                }
            }
            put(
                &self.session,
                &remote::key(&self.run_id, "control"),
                seal_control(&Control::Ask, &self.key, None)?,
            )?;
            if now_ns() > until {
                return Err(BridgeError::Handshake(
                    "ready ground (an authenticated hello)",
                    wait_s as u64,
                ));
            }
            std::thread::sleep(REPEAT);
        }
    }

    /// Tell the ground (sealed with the session key).
    pub(super) fn put(&self, c: Control) -> Result<(), BridgeError> {
        let session_key = self
            .pairing
            .lock()
            .expect("pairing lock")
            .paired
            .as_ref()
            .map(|(_, s)| s.clone());
        let bytes = seal_control(&c, &self.key, session_key.as_ref())?;
        put(&self.session, &remote::key(&self.run_id, "control"), bytes)
    }

    /// Grounds refused so far, and control messages that did not verify.
    pub(super) fn refusals(&self) -> (Vec<String>, u64) {
        (
            self.pairing.lock().expect("pairing lock").refused.clone(),
            self.auth_failures.load(Ordering::Relaxed),
        )
    }

    /// Wait, at most `within`, for the controller's report; whether it came.
    pub(super) fn await_report(&self, within: Duration) -> bool {
        let until = std::time::Instant::now() + within;
        while std::time::Instant::now() < until {
            if self.report_arrived.load(Ordering::Acquire) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.report_arrived.load(Ordering::Acquire)
    }
}

/// Only the ground's files, by name, into the run directory.
fn store_file(dir: &Path, loops: &crate::loops::LoopSpec, name: &str, bytes: Vec<u8>) -> Result<(), String> {
    let Some(path) = remote::ground_file_path(dir, loops, name) else {
        return Err(format!("{name:?} is not one of the ground's files"));
    };
    std::fs::write(path, bytes).map_err(|e| e.to_string())
}

/// A two-machine ground's view of the vehicle before pairing.
pub(super) struct Joined {
    /// The vehicle's offer.
    pub(super) offer: Offer,
    /// The vehicle's nonce.
    pub(super) vehicle: Nonce,
    /// The two machines' clocks: ground = vehicle + offset.
    pub(super) clock: ClockOffset,
}

/// Find the vehicle's offer (asking until `wait_s` is over) and probe its
/// clock, both answers sealed with the link key over our challenges. Only
/// answers that verify count; if every answer fails to verify, the keys
/// differ: [`BridgeError::Key`].
pub(super) fn join(session: &Session, key: &LinkKey, wait_s: f64) -> Result<Joined, BridgeError> {
    let until = now_ns() + (wait_s * 1e9) as u64;
    let mut unverified_rounds = 0;
    let offer = loop {
        if crate::ipc::stop_requested() {
            return Err(BridgeError::Handshake("offer from the vehicle (stopped)", 0));
        }
        let challenge = auth::random::<{ auth::NONCE_LEN }>().map_err(zerr)?;
        let answers = ask_all(session, OFFER_KEY, Some(challenge.to_vec()), QUERY_TIMEOUT)?;
        let label = format!("{} {}", purpose::OFFER, auth::to_hex(&challenge));
        if let Some(o) = answers.iter().find_map(|a| key.open(&label, a)) {
            break serde_json::from_slice::<Offer>(o)
                .map_err(|e| BridgeError::Zenoh(format!("the vehicle's offer does not decode: {e}")))?;
        }
        if !answers.is_empty() {
            unverified_rounds += 1;
            if unverified_rounds >= 3 {
                return Err(BridgeError::Key(
                    "the vehicle's offer does not verify with this --link-key: the two sites hold different keys"
                        .into(),
                ));
            }
        }
        if now_ns() > until {
            return Err(BridgeError::Handshake("offer from the vehicle", wait_s as u64));
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    if offer.protocol != PROTOCOL {
        return Err(BridgeError::Zenoh(format!(
            "the vehicle speaks handshake protocol {}, this build {PROTOCOL}: run the same selftrig on both",
            offer.protocol
        )));
    }
    let vehicle = auth::nonce_from_hex(&offer.vehicle_nonce)
        .ok_or_else(|| BridgeError::Zenoh("the vehicle's offer has no valid nonce".into()))?;
    let clock = probe_clock(session, key, &offer.run_id)?;
    Ok(Joined { offer, vehicle, clock })
}

/// The ground's end of the pairing (every two-site run).
pub(super) struct GroundEnd {
    session: Session,
    run_id: String,
    /// Sealed hello, said again whenever the vehicle asks.
    hello: Vec<u8>,
    session_key: LinkKey,
    paired: Arc<AtomicBool>,
    refused: Arc<AtomicBool>,
    auth_failures: Arc<AtomicU64>,
    _control: Subscriber<()>,
}

impl GroundEnd {
    /// Listen for the vehicle's control messages: an ask is answered with
    /// our hello; a start and an end become launcher lines
    /// ([`FromNode::PeerStarted`] in this machine's clock,
    /// [`FromNode::PeerEnded`]).
    pub(super) fn listen(
        session: &Session,
        key: &LinkKey,
        run_id: &str,
        vehicle: &Nonce,
        ground: &Nonce,
        clock: ClockOffset,
    ) -> Result<Self, BridgeError> {
        let session_key = key.session(run_id, vehicle, ground);
        let body = serde_json::to_vec(&Hello {
            run_id: run_id.to_string(),
            ground: auth::to_hex(ground),
        })
        .map_err(zerr)?;
        let hello = key.seal(purpose::HELLO, &body);
        let (paired, refused, fails) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicU64::new(0)),
        );
        let me = auth::to_hex(ground);
        let (p2, r2, f2, k2, s2) = (
            paired.clone(),
            refused.clone(),
            fails.clone(),
            key.clone(),
            session_key.clone(),
        );
        let (z, hello_key, hello2) = (session.clone(), remote::key(run_id, "hello"), hello.clone());
        let control = session
            .declare_subscriber(remote::key(run_id, "control"))
            .callback(move |s| {
                let bytes = s.payload().to_bytes();
                let decode = |k: &LinkKey| {
                    k.open(purpose::CONTROL, &bytes)
                        .and_then(|b| serde_json::from_slice::<Control>(b).ok())
                };
                let msg = decode(&s2).or_else(|| decode(&k2).filter(|c| !c.needs_session()));
                match msg {
                    None => {
                        f2.fetch_add(1, Ordering::Relaxed);
                    }
                    Some(Control::Ask) => {
                        let _ = z.put(&hello_key, hello2.clone()).wait();
                    }
                    Some(Control::Paired { ground }) if ground == me => p2.store(true, Ordering::Release),
                    Some(Control::Refused { ground }) if ground == me => r2.store(true, Ordering::Release),
                    Some(Control::Paired { .. } | Control::Refused { .. }) => {}
                    Some(Control::Start { t0_ns }) => say(&FromNode::PeerStarted {
                        t0_ns: clock.to_local(t0_ns),
                    }),
                    Some(Control::End) => say(&FromNode::PeerEnded),
                }
            })
            .wait()
            .map_err(zerr)?;
        Ok(Self {
            session: session.clone(),
            run_id: run_id.to_string(),
            hello,
            session_key,
            paired,
            refused,
            auth_failures: fails,
            _control: control,
        })
    }

    /// Say hello until the vehicle pairs with us (or refuses us), at most `wait_s`.
    pub(super) fn pair(&self, wait_s: f64) -> Result<(), BridgeError> {
        let until = now_ns() + (wait_s * 1e9) as u64;
        loop {
            if self.paired.load(Ordering::Acquire) {
                return Ok(());
            }
            if self.refused.load(Ordering::Acquire) {
                return Err(BridgeError::Refused);
            }
            if crate::ipc::stop_requested() {
                return Err(BridgeError::Handshake("pairing with the vehicle (stopped)", 0));
            }
            if now_ns() > until {
                return Err(BridgeError::Handshake("the vehicle to pair", wait_s as u64));
            }
            put(&self.session, &remote::key(&self.run_id, "hello"), self.hello.clone())?;
            std::thread::sleep(REPEAT);
        }
    }

    /// The pairing's session key.
    pub(super) fn session_key(&self) -> &LinkKey {
        &self.session_key
    }

    /// Control messages that did not verify.
    pub(super) fn auth_failures(&self) -> u64 {
        self.auth_failures.load(Ordering::Relaxed)
    }

    /// Send the ground's files ([`remote::ground_files`]) that exist in `dir` to the vehicle, each
    /// sealed and confirmed stored; returns the ones that were not, with why.
    pub(super) fn send_files(&self, dir: &Path, loops: &crate::loops::LoopSpec) -> Vec<String> {
        let mut failed = Vec::new();
        for name in remote::ground_files(loops) {
            let name = name.as_str();
            let Some(path) = remote::ground_file_path(dir, loops, name) else {
                continue;
            };
            let Ok(bytes) = std::fs::read(&path) else { continue };
            let sealed = self.session_key.seal(&format!("{} {name}", purpose::FILE), &bytes);
            let key = remote::key(&self.run_id, &format!("file/{name}"));
            match ask_all(&self.session, &key, Some(sealed), FILE_TIMEOUT) {
                Ok(a) if a.iter().any(|a| a == b"stored") => {}
                Ok(a) if a.is_empty() => failed.push(format!("{name}: no answer within {} s", FILE_TIMEOUT.as_secs())),
                Ok(a) => failed.push(format!("{name}: {}", String::from_utf8_lossy(&a[0]))),
                Err(e) => failed.push(format!("{name}: {e}")),
            }
        }
        failed
    }
}

/// One query; every answer's payload.
fn ask_all(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
) -> Result<Vec<Vec<u8>>, BridgeError> {
    let mut get = session.get(key).timeout(timeout);
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let replies = get.wait().map_err(zerr)?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            out.push(sample.payload().to_bytes().to_vec());
        }
    }
    Ok(out)
}

fn probe_clock(session: &Session, key: &LinkKey, run_id: &str) -> Result<ClockOffset, BridgeError> {
    let zkey = remote::key(run_id, "clock");
    let mut probes = Vec::with_capacity(CLOCK_PROBES as usize);
    for _ in 0..CLOCK_PROBES {
        let challenge = auth::random::<{ auth::NONCE_LEN }>().map_err(zerr)?;
        let label = format!("{} {}", purpose::CLOCK, auth::to_hex(&challenge));
        let asked = now_ns();
        let answers = ask_all(session, &zkey, Some(challenge.to_vec()), QUERY_TIMEOUT)?;
        let answered = now_ns();
        if let Some(b) = answers
            .iter()
            .find_map(|a| key.open(&label, a).and_then(|b| <[u8; 8]>::try_from(b).ok()))
        {
            probes.push((asked, u64::from_le_bytes(b), answered));
        }
    }
    ClockOffset::estimate(probes).ok_or_else(|| BridgeError::Zenoh("the vehicle's clock did not answer".into()))
}
