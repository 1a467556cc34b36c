//! The Zenoh side of the two-machine handshake ([`super::remote`] has the
//! contract): the vehicle's bridge answers the offer, clock and file
//! queries and puts the control messages; the ground's bridge asks, probes
//! the clock, reports the vehicle's start and end to its launcher and sends
//! the controller's files back. Control plane only: nothing here runs per
//! message of the graph's streams.

use super::bridge::{zerr, BridgeError};
use super::remote::{self, ClockOffset, Control, CLOCK_PROBES, GROUND_FILES, OFFER_KEY, PROTOCOL};
use super::{BridgeConfig, Offer};
use crate::clock::now_ns;
use crate::control::{say, FromNode};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use zenoh::pubsub::Subscriber;
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

/// How long one query waits for its answer.
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);
/// How long one file may take to cross (a slow link, a large samples.csv).
const FILE_TIMEOUT: Duration = Duration::from_secs(60);

/// The vehicle's end: its queryables live as long as it does.
pub(super) struct VehicleEnd {
    session: Session,
    run_id: String,
    _queryables: Vec<Queryable<()>>,
    /// The controller's report has arrived (the last of [`GROUND_FILES`]).
    report_arrived: Arc<AtomicBool>,
}

impl VehicleEnd {
    /// Answer the offer, the clock probes and the ground's files.
    pub(super) fn serve(session: &Session, cfg: &BridgeConfig, offer: &Offer) -> Result<Self, BridgeError> {
        let text = serde_json::to_vec(offer).map_err(zerr)?;
        let offer_q = session
            .declare_queryable(OFFER_KEY)
            .callback(move |q| {
                let _ = q.reply(OFFER_KEY, text.clone()).wait();
            })
            .wait()
            .map_err(zerr)?;
        let clock_key = remote::key(&cfg.run_id, "clock");
        let k = clock_key.clone();
        let clock_q = session
            .declare_queryable(&clock_key)
            .callback(move |q| {
                let _ = q.reply(&k, now_ns().to_le_bytes().to_vec()).wait();
            })
            .wait()
            .map_err(zerr)?;
        let report_arrived = Arc::new(AtomicBool::new(false));
        let (arrived, dir) = (report_arrived.clone(), cfg.out_dir.clone());
        let files_q = session
            .declare_queryable(remote::key(&cfg.run_id, "file/*"))
            .callback(move |q| {
                let name = q.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_string();
                let stored = store_file(&dir, &name, q.payload().map(|p| p.to_bytes().to_vec()));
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
            .map_err(zerr)?;
        Ok(Self {
            session: session.clone(),
            run_id: cfg.run_id.clone(),
            _queryables: vec![offer_q, clock_q, files_q],
            report_arrived,
        })
    }

    /// Tell the ground.
    pub(super) fn put(&self, c: Control) -> Result<(), BridgeError> {
        let text = serde_json::to_vec(&c).map_err(zerr)?;
        self.session
            .put(remote::key(&self.run_id, "control"), text)
            .wait()
            .map_err(zerr)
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
fn store_file(dir: &Path, name: &str, bytes: Option<Vec<u8>>) -> Result<(), String> {
    if !GROUND_FILES.contains(&name) {
        return Err(format!("{name:?} is not one of the ground's files"));
    }
    let bytes = bytes.ok_or("no payload")?;
    std::fs::write(dir.join(name), bytes).map_err(|e| e.to_string())
}

/// The ground's end.
pub(super) struct GroundEnd {
    session: Session,
    run_id: String,
    /// The two machines' clocks: ground = vehicle + offset.
    pub(super) clock: ClockOffset,
    _control: Subscriber<()>,
}

impl GroundEnd {
    /// Find the vehicle's offer (asking until `wait_s` is over), probe its
    /// clock, and listen for its control messages, which become launcher
    /// lines ([`FromNode::PeerStarted`] in this machine's clock,
    /// [`FromNode::PeerEnded`]).
    pub(super) fn join(session: &Session, wait_s: f64) -> Result<(Offer, Self), BridgeError> {
        let until = now_ns() + (wait_s * 1e9) as u64;
        let offer = loop {
            if crate::ipc::stop_requested() {
                return Err(BridgeError::Handshake("offer from the vehicle (stopped)", 0));
            }
            if let Some(o) = ask_offer(session)? {
                break o;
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
        let clock = probe_clock(session, &offer.run_id)?;
        let control = session
            .declare_subscriber(remote::key(&offer.run_id, "control"))
            .callback(
                move |s| match serde_json::from_slice::<Control>(&s.payload().to_bytes()) {
                    Ok(Control::Start { t0_ns }) => say(&FromNode::PeerStarted {
                        t0_ns: clock.to_local(t0_ns),
                    }),
                    Ok(Control::End) => say(&FromNode::PeerEnded),
                    Err(e) => eprintln!("warning: an undecodable control message from the vehicle: {e}"),
                },
            )
            .wait()
            .map_err(zerr)?;
        let end = Self {
            session: session.clone(),
            run_id: offer.run_id.clone(),
            clock,
            _control: control,
        };
        Ok((offer, end))
    }

    /// Send [`GROUND_FILES`] that exist in `dir` to the vehicle, each
    /// confirmed stored; returns the ones that were not, with why.
    pub(super) fn send_files(&self, dir: &Path) -> Vec<String> {
        let mut failed = Vec::new();
        for name in GROUND_FILES {
            let path: PathBuf = dir.join(name);
            let Ok(bytes) = std::fs::read(&path) else { continue };
            match self.ask(&format!("file/{name}"), Some(bytes), FILE_TIMEOUT) {
                Ok(Some(answer)) if answer == b"stored" => {}
                Ok(Some(answer)) => failed.push(format!("{name}: {}", String::from_utf8_lossy(&answer))),
                Ok(None) => failed.push(format!("{name}: no answer within {} s", FILE_TIMEOUT.as_secs())),
                Err(e) => failed.push(format!("{name}: {e}")),
            }
        }
        failed
    }

    fn ask(&self, what: &str, payload: Option<Vec<u8>>, timeout: Duration) -> Result<Option<Vec<u8>>, BridgeError> {
        ask(&self.session, &remote::key(&self.run_id, what), payload, timeout)
    }
}

/// One query; the first good answer's payload.
fn ask(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
) -> Result<Option<Vec<u8>>, BridgeError> {
    let mut get = session.get(key).timeout(timeout);
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let replies = get.wait().map_err(zerr)?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            return Ok(Some(sample.payload().to_bytes().to_vec()));
        }
    }
    Ok(None)
}

fn ask_offer(session: &Session) -> Result<Option<Offer>, BridgeError> {
    let Some(bytes) = ask(session, OFFER_KEY, None, QUERY_TIMEOUT)? else {
        return Ok(None);
    };
    serde_json::from_slice(&bytes)
        .map(Some)
        .map_err(|e| BridgeError::Zenoh(format!("the vehicle's offer does not decode: {e}")))
}

fn probe_clock(session: &Session, run_id: &str) -> Result<ClockOffset, BridgeError> {
    let key = remote::key(run_id, "clock");
    let mut probes = Vec::with_capacity(CLOCK_PROBES as usize);
    for _ in 0..CLOCK_PROBES {
        let asked = now_ns();
        let Some(bytes) = ask(session, &key, None, QUERY_TIMEOUT)? else {
            continue;
        };
        let answered = now_ns();
        if let Ok(b) = <[u8; 8]>::try_from(bytes.as_slice()) {
            probes.push((asked, u64::from_le_bytes(b), answered));
        }
    }
    ClockOffset::estimate(probes).ok_or_else(|| BridgeError::Zenoh("the vehicle's clock did not answer".into()))
}
