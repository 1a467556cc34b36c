//! The link's wire encoding: one frame per forwarded message, pure and
//! allocation-free (frames are written into and read from caller buffers).
//!
//! A frame is a fixed header, the payload and a CRC-32 of both, all
//! little-endian:
//!
//! | offset | size | field |
//! |---:|---:|---|
//! | 0 | 1 | [`WIRE_VERSION`] |
//! | 1 | 1 | [`Kind`] |
//! | 2 | 2 | payload length |
//! | 4 | 4 | epoch of the message's publisher |
//! | 8 | 8 | the message's sequence number |
//! | 16 | 8 | `bridge_sent_ns`: CLOCK_MONOTONIC of the sending bridge at the put |
//! | 24 | len | payload |
//! | 24 + len | 4 | CRC-32 (IEEE) of bytes `[0, 24 + len)` |
//!
//! Only what is valid travels: a command carries its `ticks` forces (48
//! bytes each), not the 64-tick array of the shared-memory message; the
//! layout version of the shared-memory structs does not travel (the frame
//! version stands for it, and the receiving bridge writes its own
//! [`LAYOUT_VERSION`]).

use crate::messages::{Command, Sample, Schedule, LAYOUT_VERSION, MAX_HORIZON};

/// Version of the frame layout; a receiver refuses any other.
pub const WIRE_VERSION: u8 = 1;

/// Bytes before the payload.
pub const HEADER_LEN: usize = 24;
/// Bytes after the payload (the checksum).
pub const TRAILER_LEN: usize = 4;

const SAMPLE_LEN: usize = 5 * 8 + 25 * 8;
const SCHEDULE_LEN: usize = 4 * 8;
const COMMAND_FIXED_LEN: usize = 4 * 8 + 4;
const FORCE_LEN: usize = 6 * 8;

/// The longest frame: a command of [`MAX_HORIZON`] ticks.
pub const MAX_FRAME: usize = HEADER_LEN + COMMAND_FIXED_LEN + MAX_HORIZON * FORCE_LEN + TRAILER_LEN;

/// Which message a frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// A [`Sample`], vehicle to ground.
    Sample = 1,
    /// A [`Command`], ground to vehicle.
    Command = 2,
    /// A [`Schedule`], ground to vehicle.
    Schedule = 3,
}

impl Kind {
    fn from_u8(b: u8) -> Option<Kind> {
        match b {
            1 => Some(Kind::Sample),
            2 => Some(Kind::Command),
            3 => Some(Kind::Schedule),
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
    #[error("frame version {0}, this build reads {WIRE_VERSION}")]
    Version(u8),
    /// Unknown message kind.
    #[error("unknown frame kind {0}")]
    Kind(u8),
    /// The checksum does not match.
    #[error("checksum mismatch")]
    Checksum,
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
    /// CLOCK_MONOTONIC of the sending bridge when it put the frame, ns.
    pub bridge_sent_ns: u64,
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
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.bytes(&x.to_le_bytes());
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
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64s(&mut self, out: &mut [f64]) {
        for x in out {
            *x = f64::from_le_bytes(self.take());
        }
    }
}

/// Write the frame around a payload that `fill` writes; returns the frame's length.
fn frame(
    buf: &mut [u8; MAX_FRAME],
    kind: Kind,
    epoch: u32,
    seq: u64,
    bridge_sent_ns: u64,
    len: usize,
    fill: impl FnOnce(&mut Writer),
) -> usize {
    let mut w = Writer { buf, at: 0 };
    w.bytes(&[WIRE_VERSION, kind as u8]);
    w.bytes(&(len as u16).to_le_bytes());
    w.bytes(&epoch.to_le_bytes());
    w.u64(seq);
    w.u64(bridge_sent_ns);
    fill(&mut w);
    debug_assert_eq!(w.at, HEADER_LEN + len);
    let crc = crc32fast::hash(&w.buf[..w.at]);
    w.bytes(&crc.to_le_bytes());
    w.at
}

/// Encode a sample into `buf`; returns the frame's length.
pub fn encode_sample(s: &Sample, bridge_sent_ns: u64, buf: &mut [u8; MAX_FRAME]) -> usize {
    frame(buf, Kind::Sample, s.epoch, s.seq, bridge_sent_ns, SAMPLE_LEN, |w| {
        w.u64(s.tick);
        w.f64s(&[s.t]);
        w.u64(s.scheduled_ns);
        w.u64(s.read_ns);
        w.u64(s.sent_ns);
        w.f64s(&s.state);
        w.f64s(&s.y_ddot);
        w.f64s(&s.applied);
    })
}

/// Encode a command's valid forces (its first `ticks`, at most
/// [`MAX_HORIZON`]) into `buf`; returns the frame's length.
pub fn encode_command(c: &Command, bridge_sent_ns: u64, buf: &mut [u8; MAX_FRAME]) -> usize {
    let n = (c.ticks as usize).min(MAX_HORIZON);
    let len = COMMAND_FIXED_LEN + n * FORCE_LEN;
    frame(buf, Kind::Command, c.epoch, c.seq, bridge_sent_ns, len, |w| {
        w.u64(c.sample_seq);
        w.u64(c.first_tick);
        w.u64(c.sample_read_ns);
        w.u64(c.sent_ns);
        w.bytes(&(n as u32).to_le_bytes());
        for f in &c.forces[..n] {
            w.f64s(f);
        }
    })
}

/// Encode a schedule into `buf`; returns the frame's length.
pub fn encode_schedule(s: &Schedule, bridge_sent_ns: u64, buf: &mut [u8; MAX_FRAME]) -> usize {
    frame(buf, Kind::Schedule, s.epoch, s.seq, bridge_sent_ns, SCHEDULE_LEN, |w| {
        w.u64(s.sample_seq);
        w.u64(s.next_tick);
        w.u64(s.sample_read_ns);
        w.u64(s.sent_ns);
    })
}

/// Check a received frame: length, version, kind, checksum.
pub fn parse(bytes: &[u8]) -> Result<Frame<'_>, WireError> {
    let min = HEADER_LEN + TRAILER_LEN;
    if bytes.len() < min {
        return Err(WireError::Truncated {
            got: bytes.len(),
            need: min,
        });
    }
    let mut r = Reader { buf: bytes, at: 0 };
    let [version, kind, l0, l1] = r.take::<4>();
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
    let crc = u32::from_le_bytes(bytes[want - TRAILER_LEN..].try_into().expect("4 bytes"));
    // The checksum first: a corrupt version or kind byte is corruption, not
    // a peer of another build.
    if crc32fast::hash(&bytes[..want - TRAILER_LEN]) != crc {
        return Err(WireError::Checksum);
    }
    if version != WIRE_VERSION {
        return Err(WireError::Version(version));
    }
    let kind = Kind::from_u8(kind).ok_or(WireError::Kind(kind))?;
    let epoch = r.u32();
    let seq = r.u64();
    let bridge_sent_ns = r.u64();
    Ok(Frame {
        kind,
        epoch,
        seq,
        bridge_sent_ns,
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

    /// The sample it carries, in the receiver's layout.
    pub fn sample(&self) -> Result<Sample, WireError> {
        let mut r = self.reader(Kind::Sample, self.payload.len() == SAMPLE_LEN)?;
        let mut s = Sample {
            layout: LAYOUT_VERSION,
            epoch: self.epoch,
            seq: self.seq,
            tick: r.u64(),
            ..Sample::default()
        };
        let mut t = [0.0];
        r.f64s(&mut t);
        s.t = t[0];
        s.scheduled_ns = r.u64();
        s.read_ns = r.u64();
        s.sent_ns = r.u64();
        r.f64s(&mut s.state);
        r.f64s(&mut s.y_ddot);
        r.f64s(&mut s.applied);
        Ok(s)
    }

    /// Write the command it carries into `out` (a loaned message: no 3 KB
    /// copy); on error `out` may be partly written and must not be sent.
    /// Entries past `ticks` keep whatever they held (nothing reads them).
    pub fn command_into(&self, out: &mut Command) -> Result<(), WireError> {
        let n = self
            .payload
            .len()
            .checked_sub(COMMAND_FIXED_LEN)
            .filter(|rest| rest % FORCE_LEN == 0)
            .map(|rest| rest / FORCE_LEN);
        let shape_ok = matches!(n, Some(n) if (1..=MAX_HORIZON).contains(&n));
        let mut r = self.reader(Kind::Command, shape_ok)?;
        let n = n.expect("checked above");
        out.sample_seq = r.u64();
        out.first_tick = r.u64();
        out.sample_read_ns = r.u64();
        out.sent_ns = r.u64();
        if r.u32() as usize != n {
            return Err(WireError::Payload {
                kind: Kind::Command,
                len: self.payload.len(),
            });
        }
        for f in &mut out.forces[..n] {
            r.f64s(f);
        }
        out.layout = LAYOUT_VERSION;
        out.ticks = n as u32;
        out.epoch = self.epoch;
        out._pad = 0;
        out.seq = self.seq;
        // Wire version 1 frames no next read: a command with forces is
        // answered at the end of its horizon (the version 2 wire carries it).
        out.next_tick = out.first_tick + n as u64;
        Ok(())
    }

    /// The schedule it carries, in the receiver's layout.
    pub fn schedule(&self) -> Result<Schedule, WireError> {
        let mut r = self.reader(Kind::Schedule, self.payload.len() == SCHEDULE_LEN)?;
        Ok(Schedule {
            layout: LAYOUT_VERSION,
            epoch: self.epoch,
            seq: self.seq,
            sample_seq: r.u64(),
            next_tick: r.u64(),
            sample_read_ns: r.u64(),
            sent_ns: r.u64(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample(seed: u64) -> Sample {
        let f = |i: usize| (seed as f64) * 0.5 + i as f64 * 1.25 - 3.0;
        Sample {
            layout: LAYOUT_VERSION,
            epoch: (seed % 7) as u32,
            seq: seed,
            tick: seed * 3 + 1,
            t: seed as f64 * 0.002,
            scheduled_ns: seed + 10,
            read_ns: seed + 11,
            sent_ns: seed + 12,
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
            sample_read_ns: seed + 5,
            sent_ns: seed + 6,
            ..Command::default()
        };
        for (j, f) in c.forces.iter_mut().enumerate() {
            *f = std::array::from_fn(|i| (j * 6 + i) as f64 + seed as f64 * 1e-3);
        }
        c
    }

    fn same_sample(a: &Sample, b: &Sample) -> bool {
        // Bitwise, so that NaN payloads compare too.
        let bits = |s: &Sample| {
            let mut v = vec![s.layout as u64, s.epoch as u64, s.seq, s.tick, s.t.to_bits()];
            v.extend([s.scheduled_ns, s.read_ns, s.sent_ns]);
            v.extend(s.state.iter().chain(&s.y_ddot).chain(&s.applied).map(|x| x.to_bits()));
            v
        };
        bits(a) == bits(b)
    }

    #[test]
    fn sample_round_trips() {
        let s = sample(42);
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_sample(&s, 777, &mut buf);
        assert_eq!(n, HEADER_LEN + SAMPLE_LEN + TRAILER_LEN);
        let f = parse(&buf[..n]).unwrap();
        assert_eq!((f.kind, f.epoch, f.seq, f.bridge_sent_ns), (Kind::Sample, 0, 42, 777));
        assert!(same_sample(&f.sample().unwrap(), &s));
    }

    #[test]
    fn a_command_carries_only_its_valid_forces() {
        let c = command(9, 3);
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_command(&c, 1, &mut buf);
        assert_eq!(n, HEADER_LEN + COMMAND_FIXED_LEN + 3 * FORCE_LEN + TRAILER_LEN);
        // Far below the shared-memory message.
        assert!(n * 10 < std::mem::size_of::<Command>());
        let mut out = Command::default();
        parse(&buf[..n]).unwrap().command_into(&mut out).unwrap();
        assert_eq!(out.ticks, 3);
        assert_eq!(out.forces[..3], c.forces[..3]);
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
    }

    #[test]
    fn schedule_round_trips() {
        let s = Schedule {
            layout: LAYOUT_VERSION,
            epoch: 2,
            seq: 5,
            sample_seq: 4,
            next_tick: 99,
            sample_read_ns: 123,
            sent_ns: 456,
        };
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_schedule(&s, 9, &mut buf);
        let back = parse(&buf[..n]).unwrap().schedule().unwrap();
        assert_eq!(
            (
                back.epoch,
                back.seq,
                back.sample_seq,
                back.next_tick,
                back.sample_read_ns,
                back.sent_ns
            ),
            (2, 5, 4, 99, 123, 456)
        );
    }

    #[test]
    fn every_refusal_names_its_cause() {
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_schedule(&Schedule::default(), 0, &mut buf);
        assert!(matches!(parse(&buf[..5]), Err(WireError::Truncated { .. })));
        assert!(matches!(parse(&buf[..n - 1]), Err(WireError::Truncated { .. })));
        assert!(matches!(parse(&buf[..n + 1]), Err(WireError::Trailing { .. })));
        let mut bad = buf;
        bad[HEADER_LEN] ^= 1;
        assert_eq!(parse(&bad[..n]), Err(WireError::Checksum));
        // Another version, correctly checksummed: a peer of another build.
        let mut other = buf;
        other[0] = WIRE_VERSION + 1;
        let crc = crc32fast::hash(&other[..n - TRAILER_LEN]);
        other[n - TRAILER_LEN..n].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(parse(&other[..n]), Err(WireError::Version(WIRE_VERSION + 1)));
        let f = parse(&buf[..n]).unwrap();
        assert!(matches!(f.sample(), Err(WireError::WrongKind { .. })));
        assert!(matches!(
            f.command_into(&mut Command::default()),
            Err(WireError::WrongKind { .. })
        ));
    }

    #[test]
    fn a_command_of_no_ticks_is_refused() {
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_command(&command(1, 0), 0, &mut buf);
        let f = parse(&buf[..n]).unwrap();
        assert!(matches!(
            f.command_into(&mut Command::default()),
            Err(WireError::Payload { .. })
        ));
    }

    proptest! {
        #[test]
        fn commands_round_trip(seed in 0u64..1_000_000, ticks in 1u32..=MAX_HORIZON as u32, sent in any::<u64>()) {
            let c = command(seed, ticks);
            let mut buf = [0u8; MAX_FRAME];
            let n = encode_command(&c, sent, &mut buf);
            let f = parse(&buf[..n]).unwrap();
            prop_assert_eq!(f.bridge_sent_ns, sent);
            let mut out = Command::default();
            f.command_into(&mut out).unwrap();
            prop_assert_eq!(out.ticks, ticks);
            prop_assert_eq!(&out.forces[..ticks as usize], &c.forces[..ticks as usize]);
            prop_assert!(out.is_valid());
        }

        #[test]
        fn any_single_bit_flip_is_refused(seed in 0u64..1000, ticks in 1u32..12, bit in 0usize..(8 * MAX_FRAME), which in 0u8..3) {
            let mut buf = [0u8; MAX_FRAME];
            let n = match which {
                0 => encode_sample(&sample(seed), seed, &mut buf),
                1 => encode_command(&command(seed, ticks), seed, &mut buf),
                _ => encode_schedule(&Schedule { seq: seed, ..Schedule::default() }, seed, &mut buf),
            };
            let bit = bit % (8 * n);
            buf[bit / 8] ^= 1 << (bit % 8);
            // CRC-32 detects every single-bit error; a flipped length byte
            // shows up as a truncated or over-long frame instead.
            prop_assert!(parse(&buf[..n]).is_err());
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            if let Ok(f) = parse(&bytes) {
                // Only a frame with a matching checksum gets here; decoding it
                // is still checked for shape.
                let _ = f.sample();
                let _ = f.schedule();
                let _ = f.command_into(&mut Command::default());
            }
        }
    }
}
