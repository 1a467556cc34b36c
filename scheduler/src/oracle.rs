//! The non-causal bound of `selftrig eval --oracle`: a trigger that knows
//! when the disturbances come.
//!
//! [`Scheduled`] samples every `inside` ticks while the sample time lies in
//! one of its windows (a gust, or a whole continuously disturbed flight),
//! every `outside` ticks between them, and never holds across a window's
//! start: the hold before a window ends at its first tick, so an onset is
//! seen when it happens, which no causal trigger can do. Searching `inside`
//! and `outside` per scenario gives the fewest samples any such schedule
//! needs for an error; it is a bound of what knowing the schedule is worth,
//! not a policy to fly.
//!
//! ```
//! use selftrig_scheduler::oracle::Scheduled;
//! use selftrig_scheduler::{DecisionInput, TriggerPolicy};
//!
//! let mut p = Scheduled::new(0.002, 2, 10, &[(1.0, 1.5)]).unwrap();
//! let at = |t| DecisionInput { t, xi: [0.0; 12], unmodelled_accel: [0.0; 6] };
//! assert_eq!(p.decide(&at(0.5)).m, 10); // between windows
//! assert_eq!(p.decide(&at(0.99)).m, 5); // lands on the window's start
//! assert_eq!(p.decide(&at(1.2)).m, 2); // inside
//! ```

use crate::policy::{DecisionInput, TriggerPolicy};
use crate::table::Decision;
use crate::MAX_HORIZON;

/// The most windows one schedule holds (fixed storage: `decide` does not
/// allocate). The families draw at most about 8 gusts in 20 s.
pub const MAX_WINDOWS: usize = 64;

/// Why a [`Scheduled`] cannot be built.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ScheduledError {
    /// An interval outside `1..=MAX_HORIZON`, or `inside > outside`.
    #[error(
        "scheduled intervals inside {inside} and outside {outside} ticks must satisfy 1 <= inside <= outside <= {max}"
    )]
    Intervals {
        /// Ticks inside a window.
        inside: u32,
        /// Ticks between windows.
        outside: u32,
        /// The cap.
        max: usize,
    },
    /// More than [`MAX_WINDOWS`] windows, or one not finite or not ordered.
    #[error("scheduled windows: {0}")]
    Windows(&'static str),
    /// A tick that is not positive and finite.
    #[error("tick {0} s must be positive and finite")]
    Tick(f64),
}

/// See the module doc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scheduled {
    dt: f64,
    inside: u32,
    outside: u32,
    windows: [(f64, f64); MAX_WINDOWS],
    n: usize,
}

impl Scheduled {
    /// Every `inside` ticks of `dt` s inside `windows` (`(start, end)` s,
    /// sorted, disjoint), every `outside` ticks elsewhere.
    pub fn new(dt: f64, inside: u32, outside: u32, windows: &[(f64, f64)]) -> Result<Self, ScheduledError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ScheduledError::Tick(dt));
        }
        if inside == 0 || inside > outside || outside as usize > MAX_HORIZON {
            return Err(ScheduledError::Intervals {
                inside,
                outside,
                max: MAX_HORIZON,
            });
        }
        if windows.len() > MAX_WINDOWS {
            return Err(ScheduledError::Windows("more than MAX_WINDOWS"));
        }
        let mut w = [(0.0, 0.0); MAX_WINDOWS];
        let mut last = f64::NEG_INFINITY;
        for (i, &(a, b)) in windows.iter().enumerate() {
            if !(a.is_finite() && b.is_finite() && a < b && a >= last) {
                return Err(ScheduledError::Windows(
                    "each (start, end) finite, start < end, sorted, disjoint",
                ));
            }
            last = b;
            w[i] = (a, b);
        }
        Ok(Self {
            dt,
            inside,
            outside,
            windows: w,
            n: windows.len(),
        })
    }
}

impl TriggerPolicy for Scheduled {
    fn name(&self) -> &'static str {
        "oracle"
    }

    fn decide(&mut self, input: &DecisionInput) -> Decision {
        let t = input.t;
        // Half a tick of slack: sample times are multiples of dt in floating point.
        let eps = 0.5 * self.dt;
        let mut m = self.outside;
        for &(a, b) in &self.windows[..self.n] {
            if t + eps >= a && t < b - eps {
                m = self.inside;
                break;
            }
            if a > t + eps {
                // The next window: land on its first tick.
                let to_start = ((a - t) / self.dt - 1e-9).ceil().max(1.0);
                if to_start < f64::from(m) {
                    m = to_start as u32;
                }
                break;
            }
        }
        Decision {
            m: m.max(1),
            v: f64::NAN,
            margin: f64::NAN,
        }
    }

    fn m_max(&self) -> u32 {
        self.outside
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t: f64) -> DecisionInput {
        DecisionInput {
            t,
            xi: [0.0; 12],
            unmodelled_accel: [0.0; 6],
        }
    }

    #[test]
    fn samples_densely_inside_and_lands_on_every_start() {
        let mut p = Scheduled::new(0.002, 3, 10, &[(0.1, 0.2), (0.5, 0.6)]).unwrap();
        let mut t = 0.0;
        let mut seen = Vec::new();
        while t < 0.8 {
            let m = p.decide(&at(t)).m;
            seen.push((t, m));
            t += f64::from(m) * 0.002;
        }
        for start in [0.1, 0.5] {
            assert!(
                seen.iter().any(|&(s, _)| (s - start).abs() < 1e-9),
                "no sample at {start}"
            );
        }
        for &(s, m) in &seen {
            let inside = (0.1..0.2 - 1e-3).contains(&s) || (0.5..0.6 - 1e-3).contains(&s);
            if inside {
                assert_eq!(m, 3, "at {s}");
            } else {
                assert!((1..=10).contains(&m), "at {s}: {m}");
            }
        }
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(Scheduled::new(0.002, 0, 10, &[]).is_err());
        assert!(Scheduled::new(0.002, 11, 10, &[]).is_err());
        assert!(Scheduled::new(0.002, 1, 65, &[]).is_err());
        assert!(Scheduled::new(0.0, 1, 10, &[]).is_err());
        assert!(Scheduled::new(0.002, 1, 10, &[(0.5, 0.4)]).is_err());
        assert!(Scheduled::new(0.002, 1, 10, &[(0.1, 0.4), (0.3, 0.5)]).is_err());
        assert!(Scheduled::new(0.002, 1, 10, &[(0.0, 1.0); MAX_WINDOWS + 1]).is_err());
        assert!(Scheduled::new(0.002, 1, 10, &[(0.1, 0.4), (0.4, 0.5)]).is_ok());
    }
}
