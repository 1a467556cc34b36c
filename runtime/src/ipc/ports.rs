//! The graph's ports: service names, the run-wide iceoryx2 settings, and
//! `Outbox` (publisher + notifier, loan/fill/send in place) and `Inbox`
//! (subscriber + listener) that every node and the raw baseline use.

use crate::clock::now_ns;
use crate::control::Totals;
use crate::loops::LoopSpec;
use crate::messages::{Plain, LAYOUT_VERSION};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use serde::{Deserialize, Serialize};
use std::fmt::Debug;
use std::time::Duration;

use super::errors::{HandshakeError, OpenError, SendError, WaitError};
use super::news::{Heard, Roll};
use super::{stopped, IpcError, Svc, WaitMode, SERVICE_ROOT};

/// Names of the run's services.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    prefix: String,
}

impl ServiceNames {
    /// The names of run `run_id`.
    pub fn new(run_id: &str) -> Self {
        Self {
            prefix: format!("{SERVICE_ROOT}/{run_id}"),
        }
    }

    /// The names of loop `i` of a run of `loops`: `selftrig/<run-id>/loop<i>`,
    /// or the run's own names when it has a single loop.
    pub fn of_loop(run_id: &str, loops: &LoopSpec, i: usize) -> Self {
        if loops.is_single() {
            Self::new(run_id)
        } else {
            Self {
                prefix: format!("{SERVICE_ROOT}/{run_id}/loop{i}"),
            }
        }
    }

    /// The iceoryx2 name of `service` in this run.
    pub fn name(&self, service: &str) -> Result<ServiceName, OpenError> {
        let name = format!("{}/{service}", self.prefix);
        ServiceName::new(&name).map_err(|source| OpenError::ServiceName { name, source })
    }

    /// `selftrig/<run-id>`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
}

pub(super) fn iox_config() -> Config {
    // An explicit default config: every process of a run uses the same
    // settings, and iceoryx2 does not warn about a missing config file.
    Config::default()
}

/// A node with our signal handling and the run-wide config (shared with `pingpong`).
pub(crate) fn create_node(name: &str) -> Result<Node<Svc>, OpenError> {
    let node_name = NodeName::new(name).map_err(|source| OpenError::NodeName {
        name: name.to_string(),
        source,
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(&iox_config())
        .create::<Svc>()
        .map_err(OpenError::Node)
}

/// A pub-sub service with the graph's settings (shared with `pingpong`),
/// opened, or created if it does not exist yet. Public so that a separate
/// program can read a live run's services with the same settings
/// (`examples/watch_samples.rs`).
pub fn pubsub<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    names: &ServiceNames,
    service: &str,
) -> Result<publish_subscribe::PortFactory<Svc, T, ()>, OpenError> {
    node.service_builder(&names.name(service)?)
        .publish_subscribe::<T>()
        .max_publishers(2)
        .max_subscribers(3)
        .max_nodes(8)
        .history_size(0)
        .subscriber_max_buffer_size(crate::replay::RECORDER_BUFFER)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|source| OpenError::PubSub {
            service: service.to_string(),
            source,
        })
}

pub(crate) fn event_service(
    node: &Node<Svc>,
    names: &ServiceNames,
    service: &str,
) -> Result<event::PortFactory<Svc>, OpenError> {
    node.service_builder(&names.name(service)?)
        .event()
        // Only event id 0 is ever sent ("a message is there"): a listener's
        // drain walks every id up to this one (iceoryx2's default is 255,
        // which made draining the costliest step of a wake).
        .event_id_max_value(1)
        .max_notifiers(2)
        .max_listeners(3)
        .max_nodes(8)
        .open_or_create()
        .map_err(|source| OpenError::Event {
            service: service.to_string(),
            source,
        })
}

/// Message counts one node saw.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Traffic {
    /// Messages published.
    pub published: u64,
    /// Deliveries to subscribers.
    pub deliveries: u64,
    /// Messages received.
    pub received: u64,
    /// Payload bytes published.
    pub bytes_published: u64,
}

impl std::ops::AddAssign for Traffic {
    /// The counts of several streams of one kind together (a graph's loops).
    fn add_assign(&mut self, o: Self) {
        self.published += o.published;
        self.deliveries += o.deliveries;
        self.received += o.received;
        self.bytes_published += o.bytes_published;
    }
}

/// Running totals of the counted streams a node publishes, for its heartbeat.
pub(super) fn totals(streams: [Option<&Traffic>; 3], activations: u64) -> Totals {
    let [sample, command, schedule] = streams.map(|t| t.copied().unwrap_or_default());
    Totals {
        sample: sample.published,
        command: command.published,
        schedule: schedule.published,
        bytes: sample.bytes_published + command.bytes_published + schedule.bytes_published,
        activations,
    }
}

/// A publisher and the notifier that wakes its reader (none for a stream
/// whose readers are woken by a [`Doorbell`] shared by many streams).
pub(crate) struct Outbox<T: Debug + ZeroCopySend + 'static> {
    publisher: Publisher<Svc, T, ()>,
    notifier: Option<(Notifier<Svc>, event::PortFactory<Svc>)>,
    wait: WaitMode,
    pub(crate) traffic: Traffic,
    _service: publish_subscribe::PortFactory<Svc, T, ()>,
}

impl<T: Debug + ZeroCopySend + Plain + 'static> Outbox<T> {
    pub(crate) fn open(
        node: &Node<Svc>,
        names: &ServiceNames,
        service: &str,
        wait: WaitMode,
    ) -> Result<Self, OpenError> {
        let e = event_service(node, names, &ready_event(service))?;
        let notifier = e.notifier_builder().create().map_err(|source| OpenError::Notifier {
            service: service.to_string(),
            source,
        })?;
        Self::with_notifier(node, names, service, wait, Some((notifier, e)))
    }

    /// A publisher that wakes no one itself: its readers are woken by a
    /// [`Doorbell`] rung once for many streams (the plant's registers).
    pub(crate) fn open_unnotified(node: &Node<Svc>, names: &ServiceNames, service: &str) -> Result<Self, OpenError> {
        Self::with_notifier(node, names, service, WaitMode::Block, None)
    }

    fn with_notifier(
        node: &Node<Svc>,
        names: &ServiceNames,
        service: &str,
        wait: WaitMode,
        notifier: Option<(Notifier<Svc>, event::PortFactory<Svc>)>,
    ) -> Result<Self, OpenError> {
        let s = pubsub::<T>(node, names, service)?;
        Ok(Self {
            publisher: s.publisher_builder().create().map_err(|source| OpenError::Publisher {
                service: service.to_string(),
                source,
            })?,
            notifier,
            wait,
            traffic: Traffic::default(),
            _service: s,
        })
    }

    /// Connect to every reader now (iceoryx2 connects a port lazily, on
    /// its first send: with many loops, that is many mappings in the
    /// first ticks of the flight).
    pub(crate) fn connect(&self) -> Result<(), HandshakeError> {
        self.publisher
            .update_connections()
            .map_err(|e| HandshakeError::Connect("a publisher", e))
    }

    /// Fill a loaned sample in place, stamp and send it, wake the reader.
    pub(crate) fn send(&mut self, fill: impl FnOnce(&mut T)) -> Result<(), SendError> {
        self.try_send(|m| {
            fill(m);
            Ok::<(), std::convert::Infallible>(())
        })
        .map(|_| ())
    }

    /// As `send`, but a failing `fill` sends nothing: a half-written message
    /// never leaves the node.
    pub(super) fn try_send<R, E>(
        &mut self,
        fill: impl FnOnce(&mut T) -> Result<R, E>,
    ) -> Result<Result<R, E>, SendError> {
        // Loaned uninitialised: no 3 KB default written before `fill`
        // writes what it sends.
        let uninit = self.publisher.loan_uninit().map_err(SendError::Loan)?;
        // SAFETY: T is Plain (every bit pattern is a valid T) and the chunk
        // is mapped shared memory, zeroed when created or holding an
        // earlier message: initialised bytes either way.
        let mut sample = unsafe { uninit.assume_init() };
        let r = match fill(sample.payload_mut()) {
            Ok(r) => r,
            Err(e) => return Ok(Err(e)),
        };
        let deliveries = sample.send().map_err(SendError::Send)?;
        self.traffic.published += 1;
        self.traffic.deliveries += deliveries as u64;
        self.traffic.bytes_published += std::mem::size_of::<T>() as u64;
        if let (WaitMode::Block, Some((notifier, _))) = (self.wait, &self.notifier) {
            notifier.notify().map_err(SendError::Notify)?;
        }
        Ok(Ok(r))
    }

    /// Its (subscribers, listeners); a stream without a notifier of its
    /// own counts its subscribers twice (its doorbell is checked apart).
    pub(crate) fn readers(&self) -> (usize, usize) {
        let subscribers = self._service.dynamic_config().number_of_subscribers();
        let listeners = self
            .notifier
            .as_ref()
            .map_or(subscribers, |(_, e)| e.dynamic_config().number_of_listeners());
        (subscribers, listeners)
    }
}

/// One notification for many streams, instead of one per loop's message:
/// the plant rings `registers.ready` once a tick after publishing every
/// loop's registers ("tick k is out"); the sampler rings `sample.ready` and
/// the controller `command.ready` once for the messages of one wake-up
/// (coalesced: see [`Doorbell::published`]). A reader woken by it looks at
/// the subscribers of the loops it is waiting on. One doorbell per stream
/// and run, under the run's own names, so a single-loop run's doorbell is
/// that loop's own `.ready` event (what a link bridge notifies and waits on).
pub(crate) struct Doorbell {
    notifier: Notifier<Svc>,
    event: event::PortFactory<Svc>,
    /// When the oldest message published since the last ring was published.
    unrung_since_ns: Option<u64>,
    /// The loops published for since the last ring, sent with it.
    roll: Roll,
    /// Where the rolls go; none for a doorbell whose ring names no loop
    /// ([`Doorbell::of_ticks`]).
    rolls: Option<RollWriter>,
}

/// The publisher of a doorbell's rolls (read by a [`RollReader`]).
struct RollWriter {
    publisher: Publisher<Svc, Roll, ()>,
    _service: publish_subscribe::PortFactory<Svc, Roll, ()>,
}

/// The service a doorbell publishes its rolls on (see [`Roll`]).
fn roll_service(stream_event: &str) -> String {
    format!("{stream_event}.roll")
}

/// Rolls a reader's subscriber keeps: one a ring, rung at most every
/// [`COALESCE_NS`]; one lost to a full buffer makes the next look a full
/// one ([`Heard::Lost`]).
const ROLL_BUFFER: usize = 64;

/// The longest a published message waits for its doorbell while its
/// publisher goes on publishing: a controller answering 40 loops in one
/// wake-up rings every 100 us, not once per command (each ring is a
/// `sendto` per listener and a wake-up) and not only after the last
/// command (600 us later for the first).
pub(crate) const COALESCE_NS: u64 = 100_000;

impl Doorbell {
    fn open(node: &Node<Svc>, names: &ServiceNames, service: &str, rolled: bool) -> Result<Self, OpenError> {
        let event = event_service(node, names, service)?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|source| OpenError::Notifier {
                service: service.to_string(),
                source,
            })?;
        let rolls = if rolled {
            let name = roll_service(service);
            let roll_service = pubsub::<Roll>(node, names, &name)?;
            let publisher = roll_service
                .publisher_builder()
                .create()
                .map_err(|source| OpenError::Publisher { service: name, source })?;
            Some(RollWriter {
                publisher,
                _service: roll_service,
            })
        } else {
            None
        };
        Ok(Self {
            notifier,
            event,
            unrung_since_ns: None,
            roll: Roll::default(),
            rolls,
        })
    }

    /// Connect to every reader now (see [`Outbox::connect`]).
    pub(crate) fn connect(&self) -> Result<(), HandshakeError> {
        match &self.rolls {
            Some(w) => w
                .publisher
                .update_connections()
                .map_err(|e| HandshakeError::Connect("a doorbell's roll", e)),
            None => Ok(()),
        }
    }

    /// The doorbell of `stream` (`<stream>.ready`) in run `run_id`, each
    /// ring with its roll (read by [`Wake::of_stream`]).
    pub(crate) fn of_stream(node: &Node<Svc>, run_id: &str, stream: &str) -> Result<Self, OpenError> {
        Self::open(node, &ServiceNames::new(run_id), &ready_event(stream), true)
    }

    /// The doorbell of `stream` whose ring says "tick k is out" for every
    /// loop (the plant's registers): no roll (heard by [`Wake::of_ticks`]).
    pub(crate) fn of_ticks(node: &Node<Svc>, run_id: &str, stream: &str) -> Result<Self, OpenError> {
        Self::open(node, &ServiceNames::new(run_id), &ready_event(stream), false)
    }

    /// Ring, with the roll of the loops published for since the last ring
    /// (no roll when none was, or for [`Doorbell::of_ticks`]).
    pub(crate) fn ring(&mut self) -> Result<(), SendError> {
        self.unrung_since_ns = None;
        if let (Some(w), false) = (&self.rolls, self.roll.is_empty()) {
            // (sent before the ring: a reader woken by it finds the roll)
            let roll = self.roll;
            w.publisher
                .loan_uninit()
                .map_err(SendError::Loan)?
                .write_payload(roll)
                .send()
                .map_err(SendError::Send)?;
            self.roll.clear();
            self.roll.seq += 1;
        }
        self.notifier.notify().map(|_| ()).map_err(SendError::Notify)
    }

    /// A message of loop `lane` for the doorbell's readers was published:
    /// ring now if the oldest unrung one has waited [`COALESCE_NS`];
    /// [`Doorbell::flush`] rings for the rest when the wake-up's work is
    /// done.
    pub(crate) fn published(&mut self, lane: usize) -> Result<(), SendError> {
        self.roll.insert(lane);
        let now = now_ns();
        match self.unrung_since_ns {
            None => {
                self.unrung_since_ns = Some(now);
                Ok(())
            }
            Some(since) if now.saturating_sub(since) >= COALESCE_NS => self.ring(),
            Some(_) => Ok(()),
        }
    }

    /// Ring if anything was published since the last ring.
    pub(crate) fn flush(&mut self) -> Result<(), SendError> {
        if self.unrung_since_ns.is_some() {
            self.ring()
        } else {
            Ok(())
        }
    }

    /// (listeners, listeners): the shape [`await_readers`] checks.
    pub(crate) fn readers(&self) -> (usize, usize) {
        let l = self.event.dynamic_config().number_of_listeners();
        (l, l)
    }
}

/// The event that says `stream` has news: `<stream>.ready`.
pub(crate) fn ready_event(stream: &str) -> String {
    format!("{stream}.ready")
}

/// A subscriber and the listener that wakes on its notifications.
pub(crate) struct Inbox<T: Debug + ZeroCopySend + 'static> {
    sub: Subscription<T>,
    wake: Wake,
    wait: WaitMode,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Inbox<T> {
    pub(crate) fn open(
        node: &Node<Svc>,
        names: &ServiceNames,
        service: &str,
        wait: WaitMode,
    ) -> Result<Self, OpenError> {
        Ok(Self {
            sub: Subscription::open(node, names, service)?,
            wake: Wake::with_rolls(node, names, &ready_event(service), None)?,
            wait,
        })
    }

    /// The next message, if one is there now.
    pub(super) fn try_next(&mut self) -> Result<Option<T>, WaitError> {
        self.sub.try_next()
    }

    /// The next message, waiting at most `timeout` (or until stopped).
    pub(crate) fn next(&mut self, timeout: Duration) -> Result<Option<T>, WaitError> {
        let deadline = now_ns() + timeout.as_nanos() as u64;
        loop {
            if let Some(m) = self.try_next()? {
                return Ok(Some(m));
            }
            let now = now_ns();
            if now >= deadline || stopped() {
                return Ok(None);
            }
            match self.wait {
                // Wake at least every 50 ms to notice a stop request.
                WaitMode::Block => {
                    self.wake
                        .timed_wait(Duration::from_nanos((deadline - now).min(50_000_000)))?;
                }
                WaitMode::Busy => std::hint::spin_loop(),
            }
        }
    }

    /// Drain everything pending and keep the newest.
    pub(crate) fn latest(&mut self) -> Result<Option<T>, WaitError> {
        let last = self.sub.latest()?;
        if self.wait == WaitMode::Block {
            self.wake.drain()?;
        }
        Ok(last)
    }
}

/// The receiving half of a split [`Inbox`]: takes messages, never waits.
pub(crate) struct Subscription<T: Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<Svc, T, ()>,
    pub(super) traffic: Traffic,
    _service: publish_subscribe::PortFactory<Svc, T, ()>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Subscription<T> {
    /// A subscriber alone, for a stream whose notifications come from
    /// elsewhere (a [`Doorbell`]).
    pub(crate) fn open(node: &Node<Svc>, names: &ServiceNames, service: &str) -> Result<Self, OpenError> {
        let s = pubsub::<T>(node, names, service)?;
        Ok(Self {
            subscriber: s
                .subscriber_builder()
                .buffer_size(4)
                .create()
                .map_err(|source| OpenError::Subscriber {
                    service: service.to_string(),
                    source,
                })?,
            traffic: Traffic::default(),
            _service: s,
        })
    }

    /// Connect to every writer now and map its data segment (iceoryx2
    /// does it lazily, on the first receive: see [`Outbox::connect`]).
    pub(super) fn connect(&self) -> Result<(), HandshakeError> {
        self.subscriber
            .update_connections()
            .map_err(|e| HandshakeError::Connect("a subscriber", e))
    }

    /// Look at the next message in place, if one is there now (no copy of
    /// the parts `look` does not read: a sampler reads a 3 KB command's
    /// header only).
    pub(super) fn try_with<R>(&mut self, look: impl FnOnce(&T) -> R) -> Result<Option<R>, WaitError> {
        match self.subscriber.receive().map_err(WaitError::Receive)? {
            Some(s) => {
                self.traffic.received += 1;
                Ok(Some(look(s.payload())))
            }
            None => Ok(None),
        }
    }

    /// The next message, if one is there now.
    pub(crate) fn try_next(&mut self) -> Result<Option<T>, WaitError> {
        match self.subscriber.receive().map_err(WaitError::Receive)? {
            Some(s) => {
                self.traffic.received += 1;
                Ok(Some(*s.payload()))
            }
            None => Ok(None),
        }
    }

    /// Take everything pending and keep the newest.
    pub(super) fn latest(&mut self) -> Result<Option<T>, WaitError> {
        let mut last = None;
        while let Some(m) = self.try_next()? {
            last = Some(m);
        }
        Ok(last)
    }
}

/// The waking half of an [`Inbox`], or a [`Doorbell`]'s listener.
pub(crate) struct Wake {
    listener: Listener<Svc>,
    _event: event::PortFactory<Svc>,
    /// A doorbell's listener hears its rolls ([`Wake::of_stream`]).
    rolls: Option<RollReader>,
}

/// The subscriber of a doorbell's rolls.
struct RollReader {
    subscriber: Subscriber<Svc, Roll, ()>,
    _service: publish_subscribe::PortFactory<Svc, Roll, ()>,
    /// The number the next roll should carry (`None` before the first).
    next: Option<u64>,
}

impl RollReader {
    fn open(node: &Node<Svc>, names: &ServiceNames, service: &str) -> Result<Self, OpenError> {
        let name = roll_service(service);
        let roll_service = pubsub::<Roll>(node, names, &name)?;
        let subscriber = roll_service
            .subscriber_builder()
            .buffer_size(ROLL_BUFFER)
            .create()
            .map_err(|source| OpenError::Subscriber { service: name, source })?;
        Ok(Self {
            subscriber,
            _service: roll_service,
            next: None,
        })
    }

    /// Every roll pending: the loops they name, or lost.
    fn drain(&mut self) -> Result<Heard, WaitError> {
        let mut loops = Roll::default();
        let mut lost = false;
        while let Some(r) = self.subscriber.receive().map_err(WaitError::Receive)? {
            let r = *r.payload();
            lost |= self.next.unwrap_or(0) != r.seq;
            self.next = Some(r.seq + 1);
            loops.union(&r);
        }
        Ok(if lost { Heard::Lost } else { Heard::Loops(loops) })
    }
}

impl Wake {
    /// The listener of event service `service`, and of its rolls if any.
    fn with_rolls(
        node: &Node<Svc>,
        names: &ServiceNames,
        service: &str,
        rolls: Option<RollReader>,
    ) -> Result<Self, OpenError> {
        let e = event_service(node, names, service)?;
        Ok(Self {
            listener: e.listener_builder().create().map_err(|source| OpenError::Listener {
                service: service.to_string(),
                source,
            })?,
            _event: e,
            rolls,
        })
    }

    /// Connect to every writer now (see [`Outbox::connect`]).
    pub(crate) fn connect(&self) -> Result<(), HandshakeError> {
        match &self.rolls {
            Some(r) => r
                .subscriber
                .update_connections()
                .map_err(|e| HandshakeError::Connect("a doorbell's roll", e)),
            None => Ok(()),
        }
    }

    /// The listener of the doorbell of `stream` in run `run_id` (see
    /// [`Doorbell::of_stream`]).
    pub(crate) fn of_stream(node: &Node<Svc>, run_id: &str, stream: &str) -> Result<Self, OpenError> {
        let (names, service) = (ServiceNames::new(run_id), ready_event(stream));
        // The roll's subscriber exists before the listener: a writer that
        // sees the listener (its readiness check) finds the subscriber too.
        let rolls = RollReader::open(node, &names, &service)?;
        Self::with_rolls(node, &names, &service, Some(rolls))
    }

    /// The listener of [`Doorbell::of_ticks`], which sends no rolls: what
    /// it hears says nothing of loops ([`Heard::Lost`]).
    pub(crate) fn of_ticks(node: &Node<Svc>, run_id: &str, stream: &str) -> Result<Self, OpenError> {
        Self::with_rolls(node, &ServiceNames::new(run_id), &ready_event(stream), None)
    }

    /// Consume every pending notification (a stale one would end the next
    /// wait at once), then every roll: the loops the rings named since the
    /// last drain, or [`Heard::Lost`] when a roll's number was skipped.
    /// (Notifications first: a roll sent after them comes with a ring of
    /// its own, which ends the next wait.)
    /// A listener without rolls knows nothing of loops: [`Heard::Lost`].
    /// Needed after a sleep elsewhere; [`Wake::timed_wait`] drains itself.
    pub(crate) fn drain(&mut self) -> Result<Heard, WaitError> {
        self.listener.try_wait(|_| {}).map_err(WaitError::Listen)?;
        self.heard()
    }

    /// Block until notified or `timeout`, then take every notification
    /// pending and every roll, as [`Wake::drain`] does: no drain is needed
    /// after it.
    ///
    /// The wait is `ppoll` on the listener's socket, then iceoryx2's
    /// non-blocking `try_wait`: the socket stays non-blocking. iceoryx2's
    /// own `timed_wait` switches it to blocking and sets its receive
    /// timeout (two `fcntl` and a `setsockopt`) before it blocks, and back
    /// to non-blocking (two more `fcntl`) to empty it after: seven system
    /// calls a wake-up where two do (at 64 loops, 2.6-3.4x fewer per node,
    /// `perf stat -e raw_syscalls:sys_enter`; docs/design.md).
    pub(crate) fn timed_wait(&mut self, timeout: Duration) -> Result<Heard, WaitError> {
        self.await_readable(timeout)?;
        self.listener.try_wait(|_| {}).map_err(WaitError::Listen)?;
        self.heard()
    }

    /// Block until the listener's socket has a notification to read, or
    /// `timeout`, or a signal (the caller then looks at its stop flag).
    fn await_readable(&self, timeout: Duration) -> Result<(), WaitError> {
        // SAFETY: the descriptor belongs to `self.listener`, which outlives
        // this call; ppoll only reads it.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut poll = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let limit = libc::timespec {
            tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec and no signal mask.
        let r = unsafe { libc::ppoll(&mut poll, 1, &limit, std::ptr::null()) };
        if r < 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() != Some(libc::EINTR) {
                return Err(WaitError::Poll(e));
            }
        }
        Ok(())
    }

    fn heard(&mut self) -> Result<Heard, WaitError> {
        match &mut self.rolls {
            Some(r) => r.drain(),
            None => Ok(Heard::Lost),
        }
    }
}

/// Wait until every outbox has its reader connected, so that no first
/// message is lost to a late subscriber (history is 0).
/// `readers` names each outbox's reader; `check` returns, per outbox, its
/// (subscribers, listeners).
pub(super) fn await_readers(
    readers: &[&'static str],
    check: impl Fn() -> Vec<(usize, usize)>,
) -> Result<(), HandshakeError> {
    let limit = Duration::from_secs(20);
    let start = now_ns();
    loop {
        let counts = check();
        if counts.iter().all(|&(s, l)| s >= 1 && l >= 1) {
            return Ok(());
        }
        if stopped() {
            return Err(HandshakeError::Stopped);
        }
        if now_ns() - start > limit.as_nanos() as u64 {
            let missing = readers
                .iter()
                .zip(&counts)
                .find(|(_, c)| c.0 == 0 || c.1 == 0)
                .map(|(name, _)| *name)
                .unwrap_or("?");
            return Err(HandshakeError::Timeout(limit, missing));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

pub(super) fn check_layout(layout: u32) -> Result<(), IpcError> {
    if layout == LAYOUT_VERSION {
        Ok(())
    } else {
        Err(IpcError::LayoutMismatch { got: layout })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A doorbell and its listener on a run of their own (real iceoryx2
    /// shared memory, one process).
    fn bell_and_wake(stream: &str) -> (Node<Svc>, Doorbell, Wake) {
        let (node, bell, wake, _) = bell_and_wake_of(stream);
        (node, bell, wake)
    }

    /// The same, and the run id they are under.
    fn bell_and_wake_of(stream: &str) -> (Node<Svc>, Doorbell, Wake, String) {
        let run_id = format!("roll-test-{}-{}", std::process::id(), now_ns());
        let node = create_node(&format!("selftrig-{run_id}")).unwrap();
        // The reader first, as in a graph: it exists before the writer rings.
        let wake = Wake::of_stream(&node, &run_id, stream).unwrap();
        let bell = Doorbell::of_stream(&node, &run_id, stream).unwrap();
        (node, bell, wake, run_id)
    }

    #[test]
    fn a_ring_carries_the_loops_published_for_and_a_skipped_roll_is_heard_as_lost() {
        let (_node, mut bell, mut wake) = bell_and_wake("sample");
        bell.published(3).unwrap();
        bell.published(200).unwrap();
        bell.flush().unwrap();
        bell.published(7).unwrap();
        bell.flush().unwrap();
        let Heard::Loops(roll) = wake.drain().unwrap() else {
            panic!("no roll was lost")
        };
        let named: Vec<usize> = (0..256).filter(|&i| roll.contains(i)).collect();
        assert_eq!(named, [3, 7, 200], "the union of both rings' rolls");
        assert_eq!(
            wake.drain().unwrap(),
            Heard::Loops(Roll::default()),
            "drained: nothing more"
        );
        // A ring with nothing published (the plant's "tick k is out") sends no roll.
        bell.ring().unwrap();
        assert_eq!(wake.drain().unwrap(), Heard::Loops(Roll::default()));
        // More rings than the reader keeps: the oldest rolls are dropped,
        // and the reader knows it.
        for i in 0..ROLL_BUFFER + 2 {
            bell.published(i % 256).unwrap();
            bell.flush().unwrap();
        }
        assert_eq!(wake.drain().unwrap(), Heard::Lost);
        // Numbered on from there: the next drain is whole again.
        bell.published(9).unwrap();
        bell.flush().unwrap();
        assert!(matches!(wake.drain().unwrap(), Heard::Loops(r) if r.contains(9) && !r.contains(3)));
    }

    #[test]
    fn a_wait_ends_on_a_ring_takes_every_ring_and_without_one_lasts_its_timeout() {
        let (_node, mut bell, mut wake, run_id) = bell_and_wake_of("command");
        // Rung three times before the wait: one wait takes them all, so the
        // next wait blocks (a ring left over would end it at once).
        for i in [1, 2, 3] {
            bell.published(i).unwrap();
            bell.flush().unwrap();
        }
        let Heard::Loops(roll) = wake.timed_wait(Duration::from_secs(5)).unwrap() else {
            panic!("no roll was lost")
        };
        assert!((1..=3).all(|i| roll.contains(i)));
        let timeout = Duration::from_millis(30);
        let start = std::time::Instant::now();
        assert_eq!(wake.timed_wait(timeout).unwrap(), Heard::Loops(Roll::default()));
        // (at least: ppoll never ends early but on a signal; how much
        // later the machine wakes it is not asserted)
        assert!(start.elapsed() >= timeout, "waited {:?}", start.elapsed());
        // A ring while it waits ends a long wait (from another thread,
        // through a node of its own, as another process would ring).
        let (go, ready) = std::sync::mpsc::channel();
        let ringer = std::thread::spawn(move || {
            let node = create_node(&format!("selftrig-ringer-{}", std::process::id())).unwrap();
            let mut bell = Doorbell::of_stream(&node, &run_id, "command").unwrap();
            go.send(()).unwrap();
            std::thread::sleep(Duration::from_millis(20));
            bell.published(5).unwrap();
            bell.flush().unwrap();
            // (kept until the ring is heard: a dropped writer's roll may go with it)
            std::thread::sleep(Duration::from_millis(500));
        });
        ready.recv().unwrap();
        wake.connect().unwrap();
        let long = Duration::from_secs(30);
        let start = std::time::Instant::now();
        let heard = wake.timed_wait(long).unwrap();
        assert!(start.elapsed() < long, "the ring ended the wait");
        ringer.join().unwrap();
        // (a second writer numbers its rolls from 0: the reader cannot
        // tell its roll from a skipped one and says Lost, look at every loop)
        assert!(
            heard == Heard::Lost || matches!(heard, Heard::Loops(r) if r.contains(5)),
            "{heard:?}"
        );
    }

    #[test]
    fn a_tick_doorbell_rings_without_a_roll_and_its_listener_knows_no_loops() {
        let run_id = format!("roll-test-ticks-{}-{}", std::process::id(), now_ns());
        let node = create_node(&format!("selftrig-{run_id}")).unwrap();
        let mut wake = Wake::of_ticks(&node, &run_id, "registers").unwrap();
        let mut bell = Doorbell::of_ticks(&node, &run_id, "registers").unwrap();
        bell.ring().unwrap();
        assert_eq!(wake.timed_wait(Duration::from_secs(1)).unwrap(), Heard::Lost);
        let roll = ServiceNames::new(&run_id)
            .name(&roll_service(&ready_event("registers")))
            .unwrap();
        let exists =
            <Svc as iceoryx2::service::Service>::does_exist(&roll, &iox_config(), MessagingPattern::PublishSubscribe);
        assert!(!exists.unwrap(), "no roll service for a tick doorbell");
    }
}
