//! The link's wire encoding, version 3: one authenticated frame per
//! forwarded message, pure and allocation-free (frames are written into and
//! read from caller buffers). Enough here to write a client in another
//! language: every field, its type, and what the receiver checks.
//!
//! A frame is a fixed header, the payload, the authentication tag of both,
//! and a CRC-32 of all three, little-endian throughout:
//!
//! | offset | size | type | field |
//! |---:|---:|---|---|
//! | 0 | 1 | u8 | [`WIRE_VERSION`] (3; byte 0 is the version in every version) |
//! | 1 | 1 | u8 | [`Kind`]: 1 sample, 2 command (3 was v1's schedule frame) |
//! | 2 | 2 | u16 | payload length `L` |
//! | 4 | 4 | u32 | epoch of the message's publisher |
//! | 8 | 4 | u32 | the message's sequence number (a message past 2^32 - 1 is not sent) |
//! | 12 | 8 | u64 | `sent_ns`: the sending bridge's put, the **vehicle's** CLOCK_MONOTONIC, ns |
//! | 20 | L | | payload (below) |
//! | 20 + L | 8 | bytes | tag: HMAC-SHA-256(session key, bytes `[0, 20 + L)`), first 8 bytes |
//! | 28 + L | 4 | u32 | CRC-32 (IEEE 802.3, as zlib's `crc32`) of bytes `[0, 28 + L)` |
//!
//! The session key is HMAC-SHA-256(link key, `"selftrig-link-v2 session\0"`
//! ‖ run id ‖ `0x00` ‖ vehicle nonce (16 B) ‖ ground nonce (16 B)), see
//! [`super::auth`] and [`super::remote`] for the pairing that agrees on it.
//! A graph of several loops (`--loops N`) carries loop `i` on the Zenoh keys
//! `selftrig/<run-id>/loop<i>/<stream>` and tags its frames with the loop's
//! key instead, HMAC-SHA-256(session key, `"selftrig-link-v2 loop\0"` ‖ `i`
//! as u32): a frame copied onto another loop's key does not verify.
//!
//! Stamps travel as **ages**: u32 ns before the frame's `sent_ns`
//! (`stamp = sent_ns - age`), so they need no clock translation;
//! `0xFFFF_FFFF` means "not stamped" (0 in the message), and an age past
//! 4.29 s is clamped to `0xFFFF_FFFE`.
//!
//! Sample payload (`L` = 120):
//!
//! | offset | size | type | field |
//! |---:|---:|---|---|
//! | 0 | 4 | u32 | tick of the reading |
//! | 4 | 8 | f64 | simulated time of the reading, s |
//! | 12 | 4 | u32 | age of `read_ns` (the sensor read) |
//! | 16 | 4 | u32 | age of `sent_ns` (the sampler's publish) |
//! | 20 | 52 | f32 × 13 | state x |
//! | 72 | 24 | f32 × 6 | measured output acceleration y'' |
//! | 96 | 24 | f32 × 6 | the force applied at the read |
//!
//! Command payload (`L` = 43 + 12 n with coding 0, 55 + 6 n with coding 1;
//! n = 0..=64 ticks):
//!
//! | offset | size | type | field |
//! |---:|---:|---|---|
//! | 0 | 4 | u32 | sequence number of the sample it answers |
//! | 4 | 4 | u32 | tick of the first force (the sampled tick) |
//! | 8 | 4 | u32 | age of `sample_read_ns` (end-to-end latency's start) |
//! | 12 | 4 | u32 | age of `sent_ns` (the controller's publish) |
//! | 16 | 1 | u8 | n, the ticks of forces (0: the answer to a refused sample, forces none) |
//! | 17 | 1 | u8 | h, ticks from the first force to the next sensor read, 1..=64 |
//! | 18 | 1 | u8 | [`ForceCoding`] of the forces: 0 raw, 1 second differences (n >= 3 only) |
//! | 19 | 24 | f32 × 6 | per-axis scale `s_a` |
//! | 43 | 12 n | i16 × 6 × n | coding 0: `q[t][a]`, tick-major |
//! | 43 | 24 + 6 (n - 2) | i16 × 6 × 2, i8 × 6 × (n - 2) | coding 1: `q[0]`, `q[1]`, then `d[t] = q[t] - 2 q[t-1] + q[t-2]` for t = 2..n |
//!
//! Forces are fixed point per axis, `f = q * s_a / 32767`: `s_a` is the
//! largest |force| on axis `a` over the horizon, so the error is at most
//! `s_a / 65534` (plus f32 rounding of `s_a`, 2^-24 relative): 15 ppm of the
//! horizon's largest force on that axis. A horizon's forces follow the
//! reference smoothly, so their second differences are small: when every
//! one fits an i8 the sender uses coding 1, which carries the same `q`
//! (lossless against coding 0) in half the bytes per tick; otherwise
//! coding 0. The receiver rebuilds `q[t] = 2 q[t-1] - q[t-2] + d[t]` and
//! refuses a `q` outside the i16 range. A non-finite force makes its axis' scale non-finite,
//! so the receiving plant refuses the command as it would the original.
//! States, outputs and applied forces are f32 (24-bit mantissa: 1 um at
//! 10 m). There is no schedule frame: the command carries the next read
//! (`h`; it may come before the horizon ends, under `--horizon`), and the
//! vehicle's sampler reads it from the command. The sample's `scheduled_ns` is not sent (no
//! ground-side figure uses it; it arrives as 0).
//!
//! The receiver checks, in order: the version byte (another is refused by
//! number), the length, the CRC (corruption), the tag (forgery, tampering,
//! another pairing), the kind and payload shape; then the bridge checks
//! freshness ([`super::auth::ReplayWindow`], [`super::auth::in_time`]).
//!
//! Versions: 1 (f64 frames, a schedule frame, no tag), 2 (the compact,
//! authenticated frame), 3 (this: the command's force coding byte and
//! second differences). Each refuses the others by number.

use super::auth::{LinkKey, TAG_LEN};
use crate::messages::{Command, Sample, LAYOUT_VERSION, MAX_HORIZON};

/// Version of the frame layout; a receiver refuses any other.
pub const WIRE_VERSION: u8 = 3;

/// Bytes before the payload.
pub const HEADER_LEN: usize = 20;
/// Bytes after the payload: the tag and the checksum.
pub const TRAILER_LEN: usize = TAG_LEN + 4;

/// Sample payload bytes.
pub const SAMPLE_LEN: usize = 4 + 8 + 2 * 4 + 25 * 4;
/// Command payload bytes before the forces.
pub const COMMAND_FIXED_LEN: usize = 4 * 4 + 3 + 6 * 4;
/// Command payload bytes per tick of forces, raw (coding 0).
pub const FORCE_LEN: usize = 6 * 2;

/// How a command's fixed-point forces are laid out (payload byte 18).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ForceCoding {
    /// `q[t][a]` as i16, tick-major.
    Raw = 0,
    /// `q[0]` and `q[1]` as i16, then each later tick's second difference
    /// `q[t] - 2 q[t-1] + q[t-2]` as i8: the same `q` in half the bytes.
    SecondDifference = 1,
}

impl ForceCoding {
    /// Force bytes of `n` ticks in this coding.
    pub fn len(self, n: usize) -> usize {
        match self {
            ForceCoding::Raw => n * FORCE_LEN,
            ForceCoding::SecondDifference => 2 * FORCE_LEN + n.saturating_sub(2) * 6,
        }
    }
}

/// The longest frame: a command of [`MAX_HORIZON`] ticks.
pub const MAX_FRAME: usize = HEADER_LEN + COMMAND_FIXED_LEN + MAX_HORIZON * FORCE_LEN + TRAILER_LEN;

/// The age that means "not stamped".
const UNSTAMPED: u32 = u32::MAX;
/// Fixed-point full scale of a force.
const Q: f64 = 32767.0;

/// Which message a frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// A [`Sample`], vehicle to ground.
    Sample = 1,
    /// A [`Command`], ground to vehicle.
    Command = 2,
}

impl Kind {
    fn from_u8(b: u8) -> Option<Kind> {
        match b {
            1 => Some(Kind::Sample),
            2 => Some(Kind::Command),
            _ => None,
        }
    }
}

/// Why a frame was refused (each is counted; none reaches a publisher).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Shorter than header and trailer, or than its own length field says.
    #[error("frame of {got} bytes is truncated (needs {need})")]
    Truncated {
        /// Bytes received.
        got: usize,
        /// Bytes the frame needs.
        need: usize,
    },
    /// Longer than its length field says.
    #[error("frame of {got} bytes has trailing bytes (expected {want})")]
    Trailing {
        /// Bytes received.
        got: usize,
        /// Bytes the header implies.
        want: usize,
    },
    /// Another frame version.
    #[error("frame version {0}, this build reads {WIRE_VERSION}: run the same selftrig on both sites")]
    Version(u8),
    /// Unknown message kind.
    #[error("unknown frame kind {0}")]
    Kind(u8),
    /// The checksum does not match (corruption).
    #[error("checksum mismatch")]
    Checksum,
    /// The tag does not verify: forged, tampered with, or of another pairing.
    #[error("authentication tag does not verify")]
    Auth,
    /// A kind other than the one the stream carries.
    #[error("expected a {want:?} frame, got {got:?}")]
    WrongKind {
        /// The stream's kind.
        want: Kind,
        /// The frame's.
        got: Kind,
    },
    /// The payload length does not fit the kind (or the command's horizon).
    #[error("{kind:?} payload of {len} bytes is malformed")]
    Payload {
        /// The frame's kind.
        kind: Kind,
        /// Its payload length.
        len: usize,
    },
    /// A field does not fit its wire type (a sequence number or tick past
    /// 2^32 - 1, a next read outside the horizon's range): the message is
    /// not sent.
    #[error("{0} does not fit the wire")]
    Range(&'static str),
}

/// A checked frame, borrowing its payload from the received bytes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame<'a> {
    /// What it carries.
    pub kind: Kind,
    /// Epoch of the message's publisher.
    pub epoch: u32,
    /// The message's sequence number.
    pub seq: u64,
    /// The sending bridge's put, the vehicle's CLOCK_MONOTONIC, ns.
    pub sent_ns: u64,
    payload: &'a [u8],
}

struct Writer<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn f32s(&mut self, v: &[f64]) {
        for x in v {
            self.bytes(&(*x as f32).to_le_bytes());
        }
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f32s(&mut self, out: &mut [f64]) {
        for x in out {
            *x = f64::from(self.f32());
        }
    }
}

fn wire_u32(v: u64, what: &'static str) -> Result<u32, WireError> {
    u32::try_from(v).map_err(|_| WireError::Range(what))
}

/// A stamp as its age before `at` (both in one clock).
fn age(stamp: u64, at: u64) -> u32 {
    if stamp == 0 {
        UNSTAMPED
    } else {
        at.saturating_sub(stamp).min(u64::from(UNSTAMPED - 1)) as u32
    }
}

/// A stamp from its age before `at`.
fn stamp(age: u32, at: u64) -> u64 {
    if age == UNSTAMPED {
        0
    } else {
        at.saturating_sub(u64::from(age)).max(1)
    }
}

/// Where a frame is put: the times its stamps are counted from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PutAt {
    /// The sender's own clock, for the ages.
    pub local_ns: u64,
    /// The same instant in the vehicle's clock, for the header.
    pub wire_ns: u64,
}

impl PutAt {
    /// Both sites read one clock.
    pub fn same_clock(now_ns: u64) -> Self {
        PutAt {
            local_ns: now_ns,
            wire_ns: now_ns,
        }
    }
}

/// Write the frame around a payload that `fill` writes; returns its length.
#[allow(clippy::too_many_arguments)]
fn frame(
    buf: &mut [u8; MAX_FRAME],
    key: &LinkKey,
    kind: Kind,
    epoch: u32,
    seq: u64,
    at: PutAt,
    len: usize,
    fill: impl FnOnce(&mut Writer),
) -> Result<usize, WireError> {
    let seq = wire_u32(seq, "sequence number")?;
    let mut w = Writer { buf, at: 0 };
    w.bytes(&[WIRE_VERSION, kind as u8]);
    w.bytes(&(len as u16).to_le_bytes());
    w.u32(epoch);
    w.u32(seq);
    w.bytes(&at.wire_ns.to_le_bytes());
    fill(&mut w);
    debug_assert_eq!(w.at, HEADER_LEN + len);
    let tag = key.tag(&[&w.buf[..w.at]]);
    w.bytes(&tag);
    let crc = crc32fast::hash(&w.buf[..w.at]);
    w.bytes(&crc.to_le_bytes());
    Ok(w.at)
}

/// Encode a sample into `buf`; returns the frame's length.
pub fn encode_sample(s: &Sample, at: PutAt, key: &LinkKey, buf: &mut [u8; MAX_FRAME]) -> Result<usize, WireError> {
    let tick = wire_u32(s.tick, "sample tick")?;
    frame(buf, key, Kind::Sample, s.epoch, s.seq, at, SAMPLE_LEN, |w| {
        w.u32(tick);
        w.bytes(&s.t.to_le_bytes());
        w.u32(age(s.read_ns, at.local_ns));
        w.u32(age(s.sent_ns, at.local_ns));
        w.f32s(&s.state);
        w.f32s(&s.y_ddot);
        w.f32s(&s.applied);
    })
}

/// Encode a command's valid forces (its first `ticks`, at most
/// [`MAX_HORIZON`]) into `buf`; returns the frame's length.
pub fn encode_command(c: &Command, at: PutAt, key: &LinkKey, buf: &mut [u8; MAX_FRAME]) -> Result<usize, WireError> {
    let n = (c.ticks as usize).min(MAX_HORIZON);
    let forces = &c.forces[..n];
    let (sample_seq, first_tick) = (
        wire_u32(c.sample_seq, "sample sequence number")?,
        wire_u32(c.first_tick, "command tick")?,
    );
    let hold = c
        .next_tick
        .checked_sub(c.first_tick)
        .filter(|h| (1..=MAX_HORIZON as u64).contains(h))
        .ok_or(WireError::Range("the next read (1..=64 ticks after the first force)"))? as u8;
    let max: [f64; 6] = std::array::from_fn(|a| forces.iter().map(|f| f[a].abs()).fold(0.0, f64::max));
    let scale = finite_scale(forces, max.map(|m| m as f32));
    let mut q = [[0i16; 6]; MAX_HORIZON];
    for (qt, f) in q.iter_mut().zip(forces) {
        *qt = std::array::from_fn(|a| quantise(f[a], scale[a]));
    }
    let q = &q[..n];
    let second_difference =
        |t: usize, a: usize| i32::from(q[t][a]) - 2 * i32::from(q[t - 1][a]) + i32::from(q[t - 2][a]);
    let fits = |t: usize| (0..6).all(|a| i8::try_from(second_difference(t, a)).is_ok());
    let coding = if n >= 3 && (2..n).all(fits) {
        ForceCoding::SecondDifference
    } else {
        ForceCoding::Raw
    };
    let len = COMMAND_FIXED_LEN + coding.len(n);
    frame(buf, key, Kind::Command, c.epoch, c.seq, at, len, |w| {
        w.u32(sample_seq);
        w.u32(first_tick);
        w.u32(age(c.sample_read_ns, at.local_ns));
        w.u32(age(c.sent_ns, at.local_ns));
        w.bytes(&[n as u8, hold, coding as u8]);
        for s in scale {
            w.bytes(&s.to_le_bytes());
        }
        let raw = match coding {
            ForceCoding::Raw => n,
            ForceCoding::SecondDifference => 2,
        };
        for qt in &q[..raw] {
            for x in qt {
                w.bytes(&x.to_le_bytes());
            }
        }
        for t in raw..n {
            for a in 0..6 {
                // Fits: checked above.
                w.bytes(&[second_difference(t, a) as i8 as u8]);
            }
        }
    })
}

/// Each axis' scale, non-finite (so the plant refuses the command) on the
/// axes that hold a non-finite or f32-overflowing force.
fn finite_scale(forces: &[[f64; 6]], scale: [f32; 6]) -> [f32; 6] {
    std::array::from_fn(|a| {
        if forces.iter().all(|f| f[a].is_finite()) && scale[a].is_finite() {
            scale[a]
        } else {
            f32::NAN
        }
    })
}

fn quantise(x: f64, scale: f32) -> i16 {
    if scale > 0.0 && scale.is_finite() {
        (x / f64::from(scale) * Q).round().clamp(-Q, Q) as i16
    } else {
        0
    }
}

fn dequantise(q: i16, scale: f32) -> f64 {
    f64::from(q) * f64::from(scale) / Q
}

/// Check a received frame: version, length, checksum, tag, kind.
pub fn parse<'a>(bytes: &'a [u8], key: &LinkKey) -> Result<Frame<'a>, WireError> {
    if let Some(&v) = bytes.first() {
        if v != WIRE_VERSION {
            return Err(WireError::Version(v));
        }
    }
    let min = HEADER_LEN + TRAILER_LEN;
    if bytes.len() < min {
        return Err(WireError::Truncated {
            got: bytes.len(),
            need: min,
        });
    }
    let mut r = Reader { buf: bytes, at: 1 };
    let [kind, l0, l1] = r.take::<3>();
    let len = u16::from_le_bytes([l0, l1]) as usize;
    let want = HEADER_LEN + len + TRAILER_LEN;
    if bytes.len() < want {
        return Err(WireError::Truncated {
            got: bytes.len(),
            need: want,
        });
    }
    if bytes.len() > want {
        return Err(WireError::Trailing { got: bytes.len(), want });
    }
    let (signed, rest) = bytes.split_at(HEADER_LEN + len);
    let (tag, crc) = rest.split_at(TAG_LEN);
    if crc32fast::hash(&bytes[..want - 4]) != u32::from_le_bytes(crc.try_into().expect("4 bytes")) {
        return Err(WireError::Checksum);
    }
    if !key.verify(&[signed], tag) {
        return Err(WireError::Auth);
    }
    let kind = Kind::from_u8(kind).ok_or(WireError::Kind(kind))?;
    let epoch = r.u32();
    let seq = u64::from(r.u32());
    let sent_ns = u64::from_le_bytes(r.take());
    Ok(Frame {
        kind,
        epoch,
        seq,
        sent_ns,
        payload: &bytes[HEADER_LEN..HEADER_LEN + len],
    })
}

impl Frame<'_> {
    fn reader(&self, want: Kind, len_ok: bool) -> Result<Reader<'_>, WireError> {
        if self.kind != want {
            return Err(WireError::WrongKind { want, got: self.kind });
        }
        if !len_ok {
            return Err(WireError::Payload {
                kind: self.kind,
                len: self.payload.len(),
            });
        }
        Ok(Reader {
            buf: self.payload,
            at: 0,
        })
    }

    /// The sample it carries, in the receiver's layout; `at_ns` is the
    /// frame's `sent_ns` in the receiver's clock.
    pub fn sample(&self, at_ns: u64) -> Result<Sample, WireError> {
        let mut r = self.reader(Kind::Sample, self.payload.len() == SAMPLE_LEN)?;
        let mut s = Sample {
            layout: LAYOUT_VERSION,
            epoch: self.epoch,
            seq: self.seq,
            tick: u64::from(r.u32()),
            t: f64::from_le_bytes(r.take()),
            scheduled_ns: 0,
            read_ns: stamp(r.u32(), at_ns),
            sent_ns: stamp(r.u32(), at_ns),
            ..Sample::default()
        };
        r.f32s(&mut s.state);
        r.f32s(&mut s.y_ddot);
        r.f32s(&mut s.applied);
        Ok(s)
    }

    /// Write the command it carries into `out` (a loaned message: no 3 KB
    /// copy); `at_ns` as for [`Frame::sample`]. On error `out` may be
    /// partly written and must not be sent. Entries past `ticks` keep
    /// whatever they held (nothing reads them).
    pub fn command_into(&self, at_ns: u64, out: &mut Command) -> Result<(), WireError> {
        let malformed = WireError::Payload {
            kind: Kind::Command,
            len: self.payload.len(),
        };
        let mut r = self.reader(Kind::Command, self.payload.len() >= COMMAND_FIXED_LEN)?;
        let sample_seq = u64::from(r.u32());
        let first_tick = u64::from(r.u32());
        let (read_age, sent_age) = (r.u32(), r.u32());
        let [ticks, hold, coding] = r.take::<3>();
        let n = usize::from(ticks);
        let coding = match coding {
            0 => ForceCoding::Raw,
            1 if n >= 3 => ForceCoding::SecondDifference,
            _ => return Err(malformed),
        };
        if n > MAX_HORIZON
            || !(1..=MAX_HORIZON).contains(&usize::from(hold))
            || self.payload.len() != COMMAND_FIXED_LEN + coding.len(n)
        {
            return Err(malformed);
        }
        let scale: [f32; 6] = std::array::from_fn(|_| r.f32());
        let raw = match coding {
            ForceCoding::Raw => n,
            ForceCoding::SecondDifference => 2,
        };
        let mut q = [[0i32; 6]; MAX_HORIZON];
        for qt in &mut q[..raw] {
            *qt = std::array::from_fn(|_| i32::from(i16::from_le_bytes(r.take())));
        }
        for t in raw..n {
            let (before, now) = (q[t - 2], q[t - 1]);
            for (a, qa) in q[t].iter_mut().enumerate() {
                let [d] = r.take::<1>();
                *qa = 2 * now[a] - before[a] + i32::from(d as i8);
                if i16::try_from(*qa).is_err() {
                    return Err(malformed);
                }
            }
        }
        for (f, qt) in out.forces[..n].iter_mut().zip(&q) {
            for ((x, &qa), s) in f.iter_mut().zip(qt).zip(scale) {
                *x = dequantise(qa as i16, s);
            }
        }
        out.sample_seq = sample_seq;
        out.first_tick = first_tick;
        out.sample_read_ns = stamp(read_age, at_ns);
        out.sent_ns = stamp(sent_age, at_ns);
        out.layout = LAYOUT_VERSION;
        out.ticks = n as u32;
        out.epoch = self.epoch;
        out._pad = 0;
        out.seq = self.seq;
        out.next_tick = out.first_tick + u64::from(hold);
        Ok(())
    }
}

/// One message through the codec and back, as the link carries it (for
/// the in-process driver's codec check): same clock, a fixed key.
pub fn round_trip_sample(s: &Sample) -> Sample {
    let key = LinkKey::from_bytes([0; 32]);
    let mut buf = [0u8; MAX_FRAME];
    let at = PutAt::same_clock(s.sent_ns.max(s.read_ns).max(1));
    match encode_sample(s, at, &key, &mut buf) {
        Ok(n) => parse(&buf[..n], &key).and_then(|f| f.sample(at.local_ns)).unwrap_or(*s),
        Err(_) => *s,
    }
}

/// The forces of a command through the codec and back (see [`round_trip_sample`]).
pub fn round_trip_command(c: &mut Command) {
    let key = LinkKey::from_bytes([0; 32]);
    let mut buf = [0u8; MAX_FRAME];
    let at = PutAt::same_clock(c.sent_ns.max(1));
    let mut out = *c;
    if let Ok(n) = encode_command(c, at, &key, &mut buf) {
        if parse(&buf[..n], &key)
            .and_then(|f| f.command_into(at.local_ns, &mut out))
            .is_ok()
        {
            c.forces[..out.ticks as usize].copy_from_slice(&out.forces[..out.ticks as usize]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn key() -> LinkKey {
        LinkKey::from_bytes([9; 32])
    }

    fn sample(seed: u64) -> Sample {
        let f = |i: usize| (seed as f64) * 0.5 + i as f64 * 1.25 - 3.0;
        Sample {
            layout: LAYOUT_VERSION,
            epoch: (seed % 7) as u32,
            seq: seed,
            tick: seed * 3 + 1,
            t: seed as f64 * 0.002,
            scheduled_ns: 0,
            read_ns: 1_000 + seed,
            sent_ns: 2_000 + seed,
            state: std::array::from_fn(f),
            y_ddot: std::array::from_fn(|i| f(i + 13)),
            applied: std::array::from_fn(|i| f(i + 19)),
        }
    }

    fn command(seed: u64, ticks: u32) -> Command {
        let mut c = Command {
            ticks,
            epoch: 3,
            seq: seed,
            sample_seq: seed + 1,
            first_tick: seed * 2,
            next_tick: seed * 2 + u64::from(ticks.max(1)),
            sample_read_ns: seed + 5,
            sent_ns: seed + 6,
            ..Command::default()
        };
        for (j, f) in c.forces.iter_mut().enumerate() {
            *f = std::array::from_fn(|i| (j * 6 + i) as f64 * 0.37 - 4.0 + seed as f64 * 1e-3);
        }
        c
    }

    const AT: PutAt = PutAt {
        local_ns: 10_000_000,
        wire_ns: 10_000_000,
    };

    #[test]
    fn sample_round_trips_within_f32() {
        let s = sample(42);
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_sample(&s, AT, &key(), &mut buf).unwrap();
        assert_eq!(n, HEADER_LEN + SAMPLE_LEN + TRAILER_LEN);
        assert_eq!(n, 152);
        let f = parse(&buf[..n], &key()).unwrap();
        assert_eq!((f.kind, f.epoch, f.seq, f.sent_ns), (Kind::Sample, 0, 42, AT.wire_ns));
        let back = f.sample(AT.local_ns).unwrap();
        assert_eq!(
            (back.tick, back.t, back.read_ns, back.sent_ns),
            (s.tick, s.t, s.read_ns, s.sent_ns)
        );
        for (a, b) in s
            .state
            .iter()
            .chain(&s.y_ddot)
            .chain(&s.applied)
            .zip(back.state.iter().chain(&back.y_ddot).chain(&back.applied))
        {
            assert!((a - b).abs() <= a.abs() * 2f64.powi(-24), "{a} vs {b}");
        }
    }

    #[test]
    fn stamps_travel_as_ages_and_unstamped_stays_zero() {
        for (st, at) in [(0u64, 5u64), (5, 5), (1, 10_000_000_000), (9_999, 10_000)] {
            let back = stamp(age(st, at), at);
            if st == 0 {
                assert_eq!(back, 0);
            } else if at - st < u64::from(UNSTAMPED - 1) {
                assert_eq!(back, st);
            } else {
                assert!(back > st, "clamped to 4.29 s");
            }
        }
    }

    #[test]
    fn a_command_carries_only_its_valid_forces_in_fixed_point() {
        let c = command(9, 3);
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_command(&c, AT, &key(), &mut buf).unwrap();
        // Smooth forces: the second-difference coding.
        assert_eq!(n, HEADER_LEN + COMMAND_FIXED_LEN + 2 * FORCE_LEN + 6 + TRAILER_LEN);
        let mut out = Command::default();
        parse(&buf[..n], &key())
            .unwrap()
            .command_into(AT.local_ns, &mut out)
            .unwrap();
        assert_eq!(out.ticks, 3);
        for a in 0..6 {
            let s = c.forces[..3].iter().map(|f| f[a].abs()).fold(0.0, f64::max);
            for j in 0..3 {
                let err = (out.forces[j][a] - c.forces[j][a]).abs();
                assert!(
                    err <= s / 65534.0 + s * 2f64.powi(-23),
                    "axis {a} tick {j}: {err} of {s}"
                );
            }
        }
        assert_eq!(out.forces[3], [0.0; 6], "entries past the horizon are not sent");
        assert_eq!(
            (
                out.epoch,
                out.seq,
                out.sample_seq,
                out.first_tick,
                out.sample_read_ns,
                out.sent_ns
            ),
            (c.epoch, c.seq, c.sample_seq, c.first_tick, c.sample_read_ns, c.sent_ns)
        );
        assert_eq!(out.next_tick, c.next_tick, "the next read crosses with the command");
    }

    /// Forces of a command decoded from its frame, and the frame's coding.
    fn through(c: &Command) -> (Command, ForceCoding, usize) {
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_command(c, AT, &key(), &mut buf).unwrap();
        let coding = match buf[HEADER_LEN + 18] {
            0 => ForceCoding::Raw,
            _ => ForceCoding::SecondDifference,
        };
        let mut out = Command::default();
        parse(&buf[..n], &key())
            .unwrap()
            .command_into(AT.local_ns, &mut out)
            .unwrap();
        (out, coding, n)
    }

    #[test]
    fn smooth_forces_cross_in_half_the_bytes_and_rough_ones_raw_with_the_same_error() {
        // A horizon along a smooth reference, 50 ticks.
        let mut smooth = command(4, 50);
        for (j, f) in smooth.forces.iter_mut().enumerate().take(50) {
            let t = j as f64 * 0.002;
            *f = std::array::from_fn(|a| 60.0 * (2.0 * t + a as f64).sin() + 3.0 * a as f64);
        }
        let (out, coding, len) = through(&smooth);
        assert_eq!(coding, ForceCoding::SecondDifference);
        assert_eq!(
            len,
            HEADER_LEN + COMMAND_FIXED_LEN + 2 * FORCE_LEN + 48 * 6 + TRAILER_LEN
        );
        // Rough forces (a new random value each tick) do not fit an i8.
        let mut rough = smooth;
        for (j, f) in rough.forces.iter_mut().enumerate().take(50) {
            *f = std::array::from_fn(|a| if (j * 7 + a * 3) % 5 < 2 { -80.0 } else { 75.0 });
        }
        let (back, rough_coding, rough_len) = through(&rough);
        assert_eq!(rough_coding, ForceCoding::Raw);
        assert_eq!(rough_len, HEADER_LEN + COMMAND_FIXED_LEN + 50 * FORCE_LEN + TRAILER_LEN);
        // Either way, the same bound as the raw fixed point.
        for (sent, got) in [(&smooth, &out), (&rough, &back)] {
            for a in 0..6 {
                let s = sent.forces[..50].iter().map(|f| f[a].abs()).fold(0.0, f64::max);
                for j in 0..50 {
                    let err = (got.forces[j][a] - sent.forces[j][a]).abs();
                    assert!(
                        err <= s / 65534.0 + s * 2f64.powi(-23),
                        "axis {a} tick {j}: {err} of {s}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_coding_that_cannot_be_is_refused() {
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_command(&command(2, 2), AT, &key(), &mut buf).unwrap();
        assert_eq!(buf[HEADER_LEN + 18], 0, "two ticks go raw");
        // Re-tag the frame as the documented client would, with coding 1 or 7.
        for bad in [1u8, 7] {
            let mut f = buf;
            f[HEADER_LEN + 18] = bad;
            let tag = key().tag(&[&f[..n - TRAILER_LEN]]);
            f[n - TRAILER_LEN..n - 4].copy_from_slice(&tag);
            let crc = crc32fast::hash(&f[..n - 4]);
            f[n - 4..n].copy_from_slice(&crc.to_le_bytes());
            let frame = parse(&f[..n], &key()).unwrap();
            assert!(matches!(
                frame.command_into(0, &mut Command::default()),
                Err(WireError::Payload { .. })
            ));
        }
    }

    #[test]
    fn a_non_finite_force_keeps_the_command_invalid() {
        let mut c = command(1, 4);
        c.forces[2][4] = f64::NAN;
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_command(&c, AT, &key(), &mut buf).unwrap();
        let mut out = Command::default();
        parse(&buf[..n], &key())
            .unwrap()
            .command_into(AT.local_ns, &mut out)
            .unwrap();
        assert!(!out.is_valid());
        c.forces[2][4] = 1e300;
        let n = encode_command(&c, AT, &key(), &mut buf).unwrap();
        parse(&buf[..n], &key())
            .unwrap()
            .command_into(AT.local_ns, &mut out)
            .unwrap();
        assert!(!out.is_valid(), "past f32's range");
    }

    #[test]
    fn a_frame_of_one_loop_does_not_verify_as_another_loops() {
        let session = key();
        let (three, five) = (session.of_loop(3), session.of_loop(5));
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_command(&command(7, 4), AT, &three, &mut buf).unwrap();
        assert!(parse(&buf[..n], &three).is_ok());
        assert_eq!(parse(&buf[..n], &five), Err(WireError::Auth), "copied onto loop 5");
        assert_eq!(parse(&buf[..n], &session), Err(WireError::Auth), "as a single loop's");
        // The same loop of the same session derives the same key.
        assert!(parse(&buf[..n], &key().of_loop(3)).is_ok());
    }

    #[test]
    fn every_refusal_names_its_cause() {
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_sample(&sample(3), AT, &key(), &mut buf).unwrap();
        assert!(matches!(parse(&buf[..5], &key()), Err(WireError::Truncated { .. })));
        assert!(matches!(parse(&buf[..n - 1], &key()), Err(WireError::Truncated { .. })));
        assert!(matches!(parse(&buf[..n + 1], &key()), Err(WireError::Trailing { .. })));
        let mut bad = buf;
        bad[HEADER_LEN] ^= 1;
        assert_eq!(parse(&bad[..n], &key()), Err(WireError::Checksum));
        // Tampered, checksum recomputed: the tag catches it.
        let fix_crc = |b: &mut [u8; MAX_FRAME]| {
            let crc = crc32fast::hash(&b[..n - 4]);
            b[n - 4..n].copy_from_slice(&crc.to_le_bytes());
        };
        fix_crc(&mut bad);
        assert_eq!(parse(&bad[..n], &key()), Err(WireError::Auth));
        assert_eq!(
            parse(&buf[..n], &LinkKey::from_bytes([8; 32])),
            Err(WireError::Auth),
            "another key"
        );
        // Versions 1 and 2 are refused by number, whatever follows.
        for old in [1u8, 2] {
            let mut v = buf;
            v[0] = old;
            assert_eq!(parse(&v[..n], &key()), Err(WireError::Version(old)));
        }
        assert!(WireError::Version(2)
            .to_string()
            .contains("frame version 2, this build reads 3"));
        let f = parse(&buf[..n], &key()).unwrap();
        assert!(matches!(
            f.command_into(0, &mut Command::default()),
            Err(WireError::WrongKind { .. })
        ));
        let mut big = sample(1);
        big.seq = 1 << 32;
        assert_eq!(
            encode_sample(&big, AT, &key(), &mut buf),
            Err(WireError::Range("sequence number"))
        );
    }

    #[test]
    fn an_answer_without_forces_crosses_with_its_next_read() {
        // A refused sample's answer: no forces, the next read one tick on.
        let mut buf = [0u8; MAX_FRAME];
        let c = command(1, 0);
        let n = encode_command(&c, AT, &key(), &mut buf).unwrap();
        assert_eq!(n, HEADER_LEN + COMMAND_FIXED_LEN + TRAILER_LEN);
        let mut out = Command::default();
        parse(&buf[..n], &key()).unwrap().command_into(0, &mut out).unwrap();
        assert_eq!((out.ticks, out.next_tick), (0, c.first_tick + 1));
        assert!(out.is_read_only());
    }

    #[test]
    fn a_next_read_outside_the_horizon_range_is_not_sent() {
        let mut buf = [0u8; MAX_FRAME];
        for next in [0, 2, 2 + MAX_HORIZON as u64 + 1] {
            let c = Command {
                next_tick: next,
                ..command(1, 3)
            };
            assert!(
                matches!(encode_command(&c, AT, &key(), &mut buf), Err(WireError::Range(_))),
                "next read {next} of a command at tick 2"
            );
        }
    }

    proptest! {
        #[test]
        fn commands_round_trip(seed in 0u64..1_000_000, ticks in 1u32..=MAX_HORIZON as u32, sent in 1u64..u64::MAX / 2) {
            let c = command(seed, ticks);
            let at = PutAt { local_ns: sent, wire_ns: sent };
            let mut buf = [0u8; MAX_FRAME];
            let n = encode_command(&c, at, &key(), &mut buf).unwrap();
            let f = parse(&buf[..n], &key()).unwrap();
            prop_assert_eq!(f.sent_ns, sent);
            let mut out = Command::default();
            f.command_into(sent, &mut out).unwrap();
            prop_assert_eq!(out.ticks, ticks);
            prop_assert!(out.is_valid());
        }

        #[test]
        fn both_codings_carry_the_same_fixed_point(ticks in 3usize..=MAX_HORIZON, forces in proptest::collection::vec(-100.0f64..100.0, 6), jitter in 0.0f64..2.0) {
            // Smooth with some roughness: near the i8 limit either way.
            let mut c = command(1, ticks as u32);
            for (j, f) in c.forces.iter_mut().enumerate().take(ticks) {
                *f = std::array::from_fn(|a| forces[a] * (0.05 * j as f64).cos() + jitter * ((j * 31 + a * 17) % 7) as f64);
            }
            let (out, _, _) = through(&c);
            for a in 0..6 {
                let s = c.forces[..ticks].iter().map(|f| f[a].abs()).fold(0.0, f64::max) as f32;
                for j in 0..ticks {
                    // Exactly the raw coding's value.
                    prop_assert_eq!(out.forces[j][a], dequantise(quantise(c.forces[j][a], s), s));
                }
            }
        }

        #[test]
        fn any_single_bit_flip_is_refused(seed in 0u64..1000, ticks in 1u32..12, bit in 0usize..(8 * MAX_FRAME), which in 0u8..2) {
            let mut buf = [0u8; MAX_FRAME];
            let n = match which {
                0 => encode_sample(&sample(seed), AT, &key(), &mut buf).unwrap(),
                _ => encode_command(&command(seed, ticks), AT, &key(), &mut buf).unwrap(),
            };
            let bit = bit % (8 * n);
            buf[bit / 8] ^= 1 << (bit % 8);
            prop_assert!(parse(&buf[..n], &key()).is_err());
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            if let Ok(f) = parse(&bytes, &key()) {
                let _ = f.sample(1);
                let _ = f.command_into(1, &mut Command::default());
            }
        }
    }
}
