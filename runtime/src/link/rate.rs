//! `--link RATE`: the capacity of the shaped link, typed.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Slowest rate accepted, bit/s: below it one 1500-byte packet takes more
/// than a second, far past anything a 2 ms control loop could use.
pub const MIN_RATE_BPS: u64 = 10_000;
/// Fastest rate accepted, bit/s (10 Gbit/s; a veth is not shaped above).
pub const MAX_RATE_BPS: u64 = 10_000_000_000;

/// The capacity of each direction of the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkRate {
    /// No shaping: the veth as fast as the kernel moves it.
    Unlimited,
    /// A token-bucket limit, bit/s.
    Bps(u64),
}

impl LinkRate {
    /// bit/s, `None` when unlimited.
    pub fn bps(self) -> Option<u64> {
        match self {
            LinkRate::Unlimited => None,
            LinkRate::Bps(b) => Some(b),
        }
    }
}

/// A `--link` value that is not a rate.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid link rate `{text}`: {why} (e.g. 1mbit, 500kbit, 2.5mbit, unlimited)")]
pub struct LinkRateError {
    text: String,
    why: String,
}

impl FromStr for LinkRate {
    type Err = LinkRateError;

    /// `unlimited`, or a number with `bit`, `kbit`, `mbit` or `gbit` (SI,
    /// as `tc` reads them: 1kbit = 1000 bit/s).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |why: &str| LinkRateError {
            text: s.to_string(),
            why: why.to_string(),
        };
        let t = s.trim().to_ascii_lowercase();
        if t == "unlimited" {
            return Ok(LinkRate::Unlimited);
        }
        let (num, scale) = [("gbit", 1e9), ("mbit", 1e6), ("kbit", 1e3), ("bit", 1.0)]
            .iter()
            .find_map(|(unit, scale)| t.strip_suffix(unit).map(|n| (n, *scale)))
            .ok_or_else(|| err("needs a unit: bit, kbit, mbit or gbit"))?;
        let value: f64 = num.trim().parse().map_err(|_| err("not a number"))?;
        let bps = value * scale;
        if !bps.is_finite() || bps < MIN_RATE_BPS as f64 || bps > MAX_RATE_BPS as f64 {
            return Err(err(&format!(
                "must be between {}kbit and {}gbit",
                MIN_RATE_BPS / 1000,
                MAX_RATE_BPS / 1_000_000_000
            )));
        }
        Ok(LinkRate::Bps(bps.round() as u64))
    }
}

impl fmt::Display for LinkRate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            LinkRate::Unlimited => f.write_str("unlimited"),
            LinkRate::Bps(b) if b % 1_000_000 == 0 => write!(f, "{}mbit", b / 1_000_000),
            LinkRate::Bps(b) if b % 1000 == 0 => write!(f, "{}kbit", b / 1000),
            LinkRate::Bps(b) => write!(f, "{b}bit"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_forms_tc_reads() {
        assert_eq!("1mbit".parse(), Ok(LinkRate::Bps(1_000_000)));
        assert_eq!("500kbit".parse(), Ok(LinkRate::Bps(500_000)));
        assert_eq!("0.25mbit".parse(), Ok(LinkRate::Bps(250_000)));
        assert_eq!(" 2.5MBIT ".parse(), Ok(LinkRate::Bps(2_500_000)));
        assert_eq!("1gbit".parse(), Ok(LinkRate::Bps(1_000_000_000)));
        assert_eq!("unlimited".parse(), Ok(LinkRate::Unlimited));
    }

    #[test]
    fn refuses_nonsense_and_absurd_magnitudes() {
        for bad in [
            "", "1", "fast", "mbit", "-1mbit", "0mbit", "nanmbit", "infmbit", "1e30gbit", "9bit", "1mb",
        ] {
            let e = bad.parse::<LinkRate>().unwrap_err().to_string();
            assert!(e.contains("invalid link rate"), "{bad}: {e}");
        }
    }

    #[test]
    fn display_parses_back() {
        for r in [
            LinkRate::Unlimited,
            LinkRate::Bps(1_000_000),
            LinkRate::Bps(250_000),
            LinkRate::Bps(12_345),
        ] {
            assert_eq!(r.to_string().parse(), Ok(r));
        }
    }
}
