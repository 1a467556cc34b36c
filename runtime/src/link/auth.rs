//! The link's authentication: the per-link secret key, the per-pairing
//! session key derived from it, the truncated HMAC-SHA-256 tag every frame
//! and control message carries, and the freshness checks (a replay window
//! on `(epoch, sequence)` and a bound on the frame's timestamp). Pure and,
//! on the per-frame path, allocation-free.
//!
//! Why HMAC-SHA-256 truncated to 64 bits: it is MAVLink 2's primitive (a
//! drone user's reference, with a 48-bit tag), built from a well-kept
//! pure-Rust crate pair; the tag is 16 bits longer than MAVLink's because
//! this link may be Ethernet, not a 57.6 kbit/s radio: an attacker
//! flooding 10^6 forged frames per second hits a 48-bit tag within about
//! 4.5 years on average, a 64-bit one within about 290,000 years. The
//! receiver counts every failed tag (`link_auth_failures`), so a flood is
//! visible long before that. docs/design.md has the full argument.
//!
//! ```
//! use selftrig_runtime::link::auth::{LinkKey, ReplayWindow};
//!
//! let key = LinkKey::from_bytes([7; 32]);
//! let session = key.session("run-1", &[1; 16], &[2; 16]);
//! let tag = session.tag(&[b"header", b"payload"]);
//! assert!(session.verify(&[b"header", b"payload"], &tag));
//! assert!(!session.verify(&[b"header", b"pAyload"], &tag));
//! // Another pairing (another ground's nonce) has another key.
//! assert!(!key.session("run-1", &[1; 16], &[3; 16]).verify(&[b"header", b"payload"], &tag));
//!
//! let mut w = ReplayWindow::default();
//! assert!(w.accept(0, 5));
//! assert!(!w.accept(0, 5), "the same frame twice");
//! assert!(w.accept(0, 3), "late but new, within the window");
//! assert!(w.accept(1, 0), "a restarted publisher's new epoch");
//! assert!(!w.accept(0, 9), "an older epoch");
//! ```

use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Bytes of a link key (256 bits, HMAC-SHA-256's block-size-friendly
/// strength; a shorter key file is refused).
pub const KEY_LEN: usize = 32;
/// Bytes of the tag on every frame and control message (HMAC-SHA-256
/// truncated to its first 64 bits).
pub const TAG_LEN: usize = 8;
/// Bytes of a pairing nonce (each site's, fresh per run).
pub const NONCE_LEN: usize = 16;

/// A frame older than this (its timestamp, in the receiver's clock) is
/// refused: a replay from before the receiving bridge's window began (it
/// restarted), or a frame no loop could use any more.
pub const MAX_AGE_NS: u64 = 1_000_000_000;
/// A frame stamped further ahead of the receiver's clock than this, plus
/// half the clock probe's round trip, is refused.
pub const MAX_AHEAD_NS: u64 = 100_000_000;

/// A per-pairing nonce.
pub type Nonce = [u8; NONCE_LEN];
/// A tag.
pub type Tag = [u8; TAG_LEN];

/// A secret key: the link's (from `--link-key FILE`, or fresh per `--link`
/// run) or a pairing's session key derived from it. Never printed.
#[derive(Clone)]
pub struct LinkKey {
    /// HMAC-SHA-256 keyed once: each tag clones the prepared state
    /// (no allocation, two compression blocks saved per frame).
    mac: Hmac<Sha256>,
}

impl std::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LinkKey(..)")
    }
}

/// Why a key file cannot be used (each one line, exit 2 at the CLI).
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// No such file.
    #[error("link key {0}: no such file (write one with `selftrig link keygen FILE` and copy it to both machines)")]
    Missing(PathBuf),
    /// It cannot be read.
    #[error("link key {0}: cannot be read: {1}")]
    Unreadable(PathBuf, std::io::Error),
    /// Group or others may read or write it.
    #[error("link key {0}: mode {1:04o} lets others read or change it (chmod 600 {0})")]
    OpenToOthers(PathBuf, u32),
    /// Not hexadecimal.
    #[error("link key {0}: not a hexadecimal key (expected {hex} hex digits, as `selftrig link keygen` writes)", hex = 2 * KEY_LEN)]
    NotHex(PathBuf),
    /// Fewer than [`KEY_LEN`] bytes.
    #[error("link key {0}: {1} bytes is too short (needs {KEY_LEN})")]
    TooShort(PathBuf, usize),
    /// The file exists already (keygen never overwrites a key).
    #[error("link key {0}: exists already (keygen never overwrites a key; remove it first)")]
    Exists(PathBuf),
    /// Writing it failed.
    #[error("link key {0}: cannot be written: {1}")]
    Write(PathBuf, std::io::Error),
}

/// `n` bytes from the kernel's random source.
pub fn random<const N: usize>() -> std::io::Result<[u8; N]> {
    use std::io::Read;
    let mut out = [0u8; N];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut out)?;
    Ok(out)
}

/// Lower-case hex.
pub fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Bytes of lower- or upper-case hex, `None` if it is not hex.
pub fn from_hex(s: &str) -> Option<Vec<u8>> {
    if s.len() % 2 != 0 {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| s.get(i..i + 2).and_then(|h| u8::from_str_radix(h, 16).ok()))
        .collect()
}

/// A nonce from its hex form (`None` if it is not [`NONCE_LEN`] bytes of hex).
pub fn nonce_from_hex(s: &str) -> Option<Nonce> {
    from_hex(s)?.try_into().ok()
}

impl LinkKey {
    /// A key of these bytes.
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        Self::keyed(&bytes)
    }

    fn keyed(bytes: &[u8]) -> Self {
        LinkKey {
            mac: Hmac::<Sha256>::new_from_slice(bytes).expect("HMAC takes a key of any length"),
        }
    }

    /// A fresh random key, and its file form.
    pub fn generate() -> std::io::Result<(Self, String)> {
        let bytes = random::<KEY_LEN>()?;
        Ok((Self::from_bytes(bytes), format!("{}\n", to_hex(&bytes))))
    }

    /// Write a fresh key to `path`, mode 0600, never over an existing file.
    pub fn write_new(path: &Path) -> Result<Self, KeyError> {
        use std::os::unix::fs::OpenOptionsExt;
        let (key, text) = LinkKey::generate().map_err(|e| KeyError::Write(path.into(), e))?;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(path)
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::AlreadyExists => KeyError::Exists(path.into()),
                _ => KeyError::Write(path.into(), e),
            })?;
        f.write_all(text.as_bytes())
            .and_then(|()| f.sync_all())
            .map_err(|e| KeyError::Write(path.into(), e))?;
        Ok(key)
    }

    /// Read a key file: [`KEY_LEN`] bytes (or more) of hex, readable by
    /// its owner only.
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        use std::os::unix::fs::PermissionsExt;
        let meta = std::fs::metadata(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => KeyError::Missing(path.into()),
            _ => KeyError::Unreadable(path.into(), e),
        })?;
        let mode = meta.permissions().mode() & 0o7777;
        if mode & 0o077 != 0 {
            return Err(KeyError::OpenToOthers(path.into(), mode));
        }
        let text = std::fs::read_to_string(path).map_err(|e| KeyError::Unreadable(path.into(), e))?;
        let bytes = from_hex(text.trim()).ok_or_else(|| KeyError::NotHex(path.into()))?;
        if bytes.len() < KEY_LEN {
            return Err(KeyError::TooShort(path.into(), bytes.len()));
        }
        Ok(Self::keyed(&bytes))
    }

    /// The session key of one pairing: run id and both sites' nonces, so a
    /// frame of another run, or of another ground holding the same link
    /// key, does not verify.
    pub fn session(&self, run_id: &str, vehicle: &Nonce, ground: &Nonce) -> LinkKey {
        let bytes: [u8; 32] = self
            .mac
            .clone()
            .chain_update(b"selftrig-link-v2 session\0")
            .chain_update(run_id.as_bytes())
            .chain_update([0])
            .chain_update(vehicle)
            .chain_update(ground)
            .finalize()
            .into_bytes()
            .into();
        LinkKey::from_bytes(bytes)
    }

    /// The frame key of loop `index` of a graph of several: the session
    /// key tagged with the loop, so a frame of one loop, copied onto
    /// another loop's Zenoh key, does not verify there (a single loop's
    /// frames use the session key itself).
    pub fn of_loop(&self, index: u32) -> LinkKey {
        let bytes: [u8; 32] = self
            .mac
            .clone()
            .chain_update(b"selftrig-link-v2 loop\0")
            .chain_update(index.to_le_bytes())
            .finalize()
            .into_bytes()
            .into();
        LinkKey::from_bytes(bytes)
    }

    /// The tag of the concatenation of `parts`.
    pub fn tag(&self, parts: &[&[u8]]) -> Tag {
        let mut m = self.mac.clone();
        for p in parts {
            m.update(p);
        }
        let full = m.finalize().into_bytes();
        let mut t = [0u8; TAG_LEN];
        t.copy_from_slice(&full[..TAG_LEN]);
        t
    }

    /// Whether `tag` is the tag of `parts` (compared in constant time).
    pub fn verify(&self, parts: &[&[u8]], tag: &[u8]) -> bool {
        let mut m = self.mac.clone();
        for p in parts {
            m.update(p);
        }
        tag.len() == TAG_LEN && m.verify_truncated_left(tag).is_ok()
    }

    /// A control-plane message: `tag || body`, the tag over `what` and the body.
    pub fn seal(&self, what: &str, body: &[u8]) -> Vec<u8> {
        let mut out = self.tag(&[what.as_bytes(), b"\0", body]).to_vec();
        out.extend_from_slice(body);
        out
    }

    /// The body of a sealed message, if its tag verifies.
    pub fn open<'a>(&self, what: &str, sealed: &'a [u8]) -> Option<&'a [u8]> {
        let (tag, body) = sealed.split_at_checked(TAG_LEN)?;
        self.verify(&[what.as_bytes(), b"\0", body], tag).then_some(body)
    }
}

/// Which `(epoch, sequence)` pairs of one stream a receiver has accepted:
/// the highest, and a bitmap of the [`ReplayWindow::WIDTH`] below it (as
/// IPsec and DTLS keep). A frame is new if its epoch is higher, or if, in
/// the same epoch, its sequence is higher or inside the window and not yet
/// seen. Updated only for frames whose tag verified.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplayWindow {
    started: bool,
    epoch: u32,
    top: u64,
    /// Bit i: `top - i` was accepted.
    seen: u64,
}

impl ReplayWindow {
    /// Sequence numbers below the highest that are still told apart.
    pub const WIDTH: u64 = 64;

    /// Whether `(epoch, seq)` is new; if so it is recorded.
    pub fn accept(&mut self, epoch: u32, seq: u64) -> bool {
        if !self.started || epoch > self.epoch {
            *self = ReplayWindow {
                started: true,
                epoch,
                top: seq,
                seen: 1,
            };
            return true;
        }
        if epoch < self.epoch {
            return false;
        }
        if seq > self.top {
            let shift = seq - self.top;
            self.seen = if shift >= Self::WIDTH { 0 } else { self.seen << shift };
            self.seen |= 1;
            self.top = seq;
            return true;
        }
        let back = self.top - seq;
        if back >= Self::WIDTH || self.seen & (1 << back) != 0 {
            return false;
        }
        self.seen |= 1 << back;
        true
    }
}

/// Whether a frame stamped `sent_ns` (already in the receiver's clock) is
/// within the time bound at `now_ns`: at most [`MAX_AGE_NS`] old and at
/// most [`MAX_AHEAD_NS`] plus `clock_error_ns` ahead.
pub fn in_time(sent_ns: u64, now_ns: u64, clock_error_ns: u64) -> bool {
    now_ns.saturating_sub(sent_ns) <= MAX_AGE_NS && sent_ns.saturating_sub(now_ns) <= MAX_AHEAD_NS + clock_error_ns
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn the_window_refuses_each_replay_and_accepts_each_new_frame() {
        let mut w = ReplayWindow::default();
        for s in 0..200 {
            assert!(w.accept(0, s));
            assert!(!w.accept(0, s));
        }
        // Out of order within the window.
        assert!(w.accept(0, 300));
        assert!(w.accept(0, 250));
        assert!(!w.accept(0, 250));
        // Below the window: refused even though never seen.
        assert!(!w.accept(0, 300 - ReplayWindow::WIDTH));
        assert!(w.accept(0, 301));
        assert!(w.accept(2, 1));
        assert!(!w.accept(1, 1000));
    }

    #[test]
    fn the_time_bound_is_one_second_back_and_a_little_ahead() {
        let now = 10_000_000_000;
        assert!(in_time(now, now, 0));
        assert!(in_time(now - MAX_AGE_NS, now, 0));
        assert!(!in_time(now - MAX_AGE_NS - 1, now, 0));
        assert!(in_time(now + MAX_AHEAD_NS + 5, now, 5));
        assert!(!in_time(now + MAX_AHEAD_NS + 6, now, 5));
    }

    #[test]
    fn sealed_messages_open_only_with_their_key_and_purpose() {
        let k = LinkKey::from_bytes([1; 32]);
        let s = k.seal("hello", b"{}");
        assert_eq!(k.open("hello", &s), Some(&b"{}"[..]));
        assert_eq!(k.open("start", &s), None);
        assert_eq!(LinkKey::from_bytes([2; 32]).open("hello", &s), None);
        assert_eq!(k.open("hello", &s[..3]), None);
    }

    #[test]
    fn key_files_are_checked() {
        let dir = tempdir();
        let p = dir.join("k");
        LinkKey::write_new(&p).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().permissions().mode() & 0o777, 0o600);
        LinkKey::load(&p).unwrap();
        assert!(matches!(LinkKey::write_new(&p), Err(KeyError::Exists(_))));
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(matches!(LinkKey::load(&p), Err(KeyError::OpenToOthers(_, 0o644))));
        let short = dir.join("short");
        std::fs::write(&short, "abcd\n").unwrap();
        std::fs::set_permissions(&short, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(matches!(LinkKey::load(&short), Err(KeyError::TooShort(_, 2))));
        std::fs::write(&short, "not hex at all").unwrap();
        assert!(matches!(LinkKey::load(&short), Err(KeyError::NotHex(_))));
        assert!(matches!(LinkKey::load(&dir.join("none")), Err(KeyError::Missing(_))));
        let _ = std::fs::remove_dir_all(dir);
    }

    fn tempdir() -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "selftrig-auth-{}-{}",
            std::process::id(),
            crate::clock::now_ns()
        ));
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}
