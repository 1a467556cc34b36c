//! The recorder: a thread of the launcher, one more subscriber on every
//! message service of every loop, that writes each message it takes into
//! that service's iceoryx2 record file. The nodes do nothing for it (a
//! publisher delivers to one more subscriber, in shared memory), so the
//! file I/O stays out of every node's tick.

use super::files::{header_bytes, Plain, RecordWriter};
use super::{RecordError, RECORD_DIR};
use crate::clock::now_ns;
use crate::ipc::{pubsub, ServiceNames};
use crate::loops::LoopSpec;
use crate::messages::{Command, Sample};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2_userland_record_and_replay::prelude::ServiceTypes;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How many messages the recorder's subscriber holds per service: at one
/// message per 2 ms tick, 256 ms of slack before the oldest is overwritten
/// (the publisher never waits for the recorder). It sizes every publisher's
/// shared memory (`subscriber_max_buffer_size`), so it stays small.
pub const RECORDER_BUFFER: usize = 128;

/// How long the recorder sleeps between rounds: half its buffer at the
/// fastest a service can publish (one message per tick per loop), so a
/// round may come a whole period late before a message is lost (2 ms
/// ticks: a 128 ms poll, 8 wake-ups a second; each wake-up costs about
/// 13 us of CPU on the 2-core VM before it drains anything, so the period
/// is most of the recorder's cost). It polls rather than waits on the
/// services' events so that publishers notify no extra listener (their
/// cost stays the nodes' own); each wake-up drains every message waiting.
/// A message lost all the same is counted (summary.json
/// `recording.unrecorded`) and the record refuses to replay.
pub fn poll_period(tick: Duration) -> Duration {
    (tick * (RECORDER_BUFFER / 2) as u32).clamp(Duration::from_millis(1), Duration::from_millis(250))
}

/// The write buffers of all the recorder's files together: each file's
/// block is this shared out ([`block_of`]), 1 MiB each for one loop.
pub const RECORDER_MEMORY: usize = 8 * 1024 * 1024;

/// The block of each of `files` record files: [`RECORDER_MEMORY`] shared
/// out, within what [`DirectAppend`](super::direct::DirectAppend) takes
/// (the fewer the files, the larger and cheaper each write).
pub fn block_of(files: usize) -> usize {
    (RECORDER_MEMORY / files.max(1)).clamp(super::direct::MIN_BLOCK, super::direct::MAX_BLOCK)
}

/// The recorder's SCHED_FIFO priority when the nodes have theirs: the
/// lowest, below every node and above all SCHED_OTHER load (a build), which
/// could otherwise hold it off for a whole poll period.
pub const RECORDER_FIFO_PRIORITY: u8 = 1;

/// What the recorder wrote (`record/recording.json`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RecordingStats {
    /// Records written per file (`loop0/sample.iox2`, ... or `sample.iox2`).
    pub records: BTreeMap<String, u64>,
    /// Bytes written, every file.
    pub bytes: u64,
    /// Wall time recorded, s.
    pub wall_s: f64,
    /// CPU time of the recorder thread, s.
    pub cpu_s: f64,
    /// The recorder ran under SCHED_FIFO ([`RECORDER_FIFO_PRIORITY`]).
    #[serde(default)]
    pub fifo: bool,
}

impl RecordingStats {
    /// Records of the samples as the sampler published them and of the
    /// commands as the controller published them (in a `--link` run the
    /// ground's, [`GROUND_PREFIX`]): what the nodes' own counts must equal
    /// for the record to be whole.
    pub fn as_published(&self) -> (u64, u64) {
        let has_ground = self.records.keys().any(|k| k.contains(GROUND_PREFIX));
        let sum = |file: &str, ground: bool| -> u64 {
            self.records
                .iter()
                .filter(|(k, _)| k.ends_with(file) && k.contains(GROUND_PREFIX) == ground)
                .map(|(_, n)| n)
                .sum()
        };
        (sum("sample.iox2", false), sum("command.iox2", has_ground))
    }
}

/// A message that carries its publish instant (CLOCK_MONOTONIC, ns): its
/// record's timestamp, so the record's timeline is when it was published,
/// not when the recorder's poll happened to take it.
pub trait Published {
    /// When it was published, ns.
    fn sent_ns(&self) -> u64;
}

impl Published for Sample {
    fn sent_ns(&self) -> u64 {
        self.sent_ns
    }
}

impl Published for Command {
    fn sent_ns(&self) -> u64 {
        self.sent_ns
    }
}

/// One recorded service.
/// (Created, used and dropped in the recorder thread: iceoryx2 ports stay on one thread.)
trait Stream {
    /// Write every message waiting (timestamps after `start_ns`); how many.
    fn drain(&mut self, start_ns: u64) -> Result<usize, RecordError>;
    fn name(&self) -> &str;
    fn records(&self) -> (u64, u64);
    /// Write out what is buffered.
    fn finish(self: Box<Self>) -> Result<(), RecordError>;
}

struct Typed<T: std::fmt::Debug + ZeroCopySend + Plain + Published> {
    label: String,
    sub: Subscriber<ipc::Service, T, ()>,
    _service: PortFactory<ipc::Service, T, ()>,
    writer: RecordWriter,
}

impl<T: std::fmt::Debug + ZeroCopySend + Plain + Published> Stream for Typed<T> {
    fn drain(&mut self, start_ns: u64) -> Result<usize, RecordError> {
        let mut n = 0;
        loop {
            let sample = self.sub.receive().map_err(|e| RecordError::Write {
                path: self.label.clone().into(),
                what: format!("receive: {e:?}"),
            })?;
            let Some(s) = sample else { return Ok(n) };
            self.writer.write(
                Duration::from_nanos(s.payload().sent_ns().saturating_sub(start_ns)),
                header_bytes(s.header()),
                super::files::bytes_of(s.payload()),
            )?;
            n += 1;
        }
    }

    fn name(&self) -> &str {
        &self.label
    }

    fn records(&self) -> (u64, u64) {
        (self.writer.records, self.writer.payload_bytes)
    }

    fn finish(self: Box<Self>) -> Result<(), RecordError> {
        self.writer.finish()
    }
}

fn open<T: std::fmt::Debug + ZeroCopySend + Plain + Published>(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    service: &str,
    dir: &Path,
    file: &str,
    label: String,
    block: usize,
) -> Result<Box<dyn Stream>, RecordError> {
    let factory = pubsub::<T>(node, names, service).map_err(|e| RecordError::Open(e.to_string()))?;
    let sub = factory
        .subscriber_builder()
        .buffer_size(RECORDER_BUFFER)
        .create()
        .map_err(|e| RecordError::Open(format!("subscriber on {service}: {e:?}")))?;
    let details = factory.static_config().message_type_details();
    let types = ServiceTypes {
        payload: details.payload,
        user_header: details.user_header,
        system_header: details.header,
    };
    let record = dir.join(RECORD_DIR);
    std::fs::create_dir_all(&record).map_err(|e| RecordError::Read {
        path: record.clone(),
        source: e,
    })?;
    let path = record.join(file);
    // A run directory is reused by a rerun: its old record goes.
    let _ = std::fs::remove_file(&path);
    let name = names.name(service).map_err(|e| RecordError::Open(e.to_string()))?;
    let writer = RecordWriter::create(&path, name.as_str(), &types, block)?;
    Ok(Box::new(Typed {
        label,
        sub,
        _service: factory,
        writer,
    }))
}

/// The recorder thread of one run.
pub struct MessageRecorder {
    done: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<Result<RecordingStats, RecordError>>,
    run_dir: PathBuf,
}

/// The message services recorded, in each loop's directory.
pub const SERVICES: [&str; 2] = ["sample", "command"];

/// The prefix of the ground's record files in a `--link` run
/// (`record/ground-sample.iox2`, `record/ground-command.iox2`): the samples
/// as the controller received them from its bridge and the commands as it
/// published them, beside the vehicle's `sample.iox2` (as the sampler read
/// them) and `command.iox2` (as the plant's bridge delivered them).
pub const GROUND_PREFIX: &str = "ground-";

impl MessageRecorder {
    /// Subscribe to every loop's services of run `run_id` (before any node
    /// publishes: nothing is missed) and start writing under each loop's
    /// `record/`; `ground_run_id`: a `--link` run's ground site, here too,
    /// whose services are recorded beside ([`GROUND_PREFIX`]); `tick` is the
    /// loops' control period (the fastest a service publishes: one message
    /// per tick); `fifo`: the nodes run under SCHED_FIFO, the recorder just
    /// below them.
    pub fn start(
        run_id: &str,
        ground_run_id: Option<&str>,
        loops: &LoopSpec,
        run_dir: &Path,
        tick: Duration,
        fifo: bool,
    ) -> Result<Self, RecordError> {
        let done = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (d, run_id, loops, dir) = (done.clone(), run_id.to_string(), *loops, run_dir.to_path_buf());
        let ground_run_id = ground_run_id.map(str::to_string);
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let opened = (|| {
                    let node = crate::ipc::create_node(&format!("selftrig-recorder-{run_id}"))
                        .map_err(|e| RecordError::Open(e.to_string()))?;
                    let mut streams: Vec<Box<dyn Stream>> = Vec::new();
                    let sites = if ground_run_id.is_some() { 2 } else { 1 };
                    let block = block_of(loops.count() * sites * SERVICES.len());
                    for i in 0..loops.count() {
                        let names = ServiceNames::of_loop(&run_id, &loops, i);
                        let ldir = loops.dir(&dir, i);
                        let prefix = if loops.is_single() {
                            String::new()
                        } else {
                            format!("loop{i}/")
                        };
                        let file = |site: &str, s: &str| format!("{site}{s}.iox2");
                        let label = |site: &str, s: &str| format!("{prefix}{}", file(site, s));
                        let mut sites = vec![(names, "")];
                        if let Some(g) = &ground_run_id {
                            sites.push((ServiceNames::of_loop(g, &loops, i), GROUND_PREFIX));
                        }
                        for (names, site) in &sites {
                            let (f, l) = (file(site, "sample"), label(site, "sample"));
                            streams.push(open::<Sample>(&node, names, "sample", &ldir, &f, l, block)?);
                            let (f, l) = (file(site, "command"), label(site, "command"));
                            streams.push(open::<Command>(&node, names, "command", &ldir, &f, l, block)?);
                        }
                    }
                    Ok((node, streams))
                })();
                let (_node, mut streams) = match opened {
                    Ok(v) => {
                        let _ = ready_tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return Ok(RecordingStats::default());
                    }
                };
                // Refused (no privilege): it polls as SCHED_OTHER, and a lost
                // message is still counted.
                let fifo = fifo && crate::rt::set_fifo(RECORDER_FIFO_PRIORITY).is_ok();
                let (start, start_ns) = (Instant::now(), now_ns());
                let cpu0 = thread_cpu_s();
                let poll = poll_period(tick);
                loop {
                    let finishing = d.load(Ordering::Acquire);
                    for s in streams.iter_mut() {
                        s.drain(start_ns)?;
                    }
                    if finishing {
                        break;
                    }
                    std::thread::sleep(poll);
                }
                let mut stats = RecordingStats {
                    wall_s: start.elapsed().as_secs_f64(),
                    fifo,
                    ..Default::default()
                };
                for s in streams {
                    let (n, bytes) = s.records();
                    stats.records.insert(s.name().to_string(), n);
                    stats.bytes += bytes;
                    s.finish()?;
                }
                stats.cpu_s = thread_cpu_s() - cpu0;
                Ok(stats)
            })
            .map_err(|e| RecordError::Open(format!("recorder thread: {e}")))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                done,
                handle,
                run_dir: run_dir.to_path_buf(),
            }),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(RecordError::Open("the recorder thread died".into())),
        }
    }

    /// Take what is still waiting, close the files and write
    /// `record/recording.json` (call after the nodes have ended).
    pub fn finish(self) -> Result<RecordingStats, RecordError> {
        self.done.store(true, Ordering::Release);
        let stats = self
            .handle
            .join()
            .map_err(|_| RecordError::Open("the recorder thread panicked".into()))??;
        let path = self.run_dir.join(RECORD_DIR).join(super::STATS_FILE);
        if let Some(parent) = path.parent() {
            let _ = std::fs::create_dir_all(parent);
        }
        let text = serde_json::to_string_pretty(&stats).expect("stats serialise");
        crate::record::write_atomic(&path, text.as_bytes()).map_err(|e| RecordError::Read { path, source: e })?;
        Ok(stats)
    }
}

/// CPU time of the calling thread, s.
pub fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}
