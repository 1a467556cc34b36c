//! One policy of a list, with its parameters, as `bench link --policies`
//! names them: `periodic:8`, `periodic:1:horizon=10`, `adaptive:tol=0.5mm`,
//! `self-triggered:m-max=20`, `self-triggered:spread=0.2`.
//!
//! The grammar is `KIND[:TICKS][:KEY=VALUE]...`: `KIND` is a `--policy`
//! value, a bare number is periodic's interval, and the keys are the CLI
//! options of the same name (`interval`, `horizon`, `m-max`, `tol` for the
//! position budget or tolerance, with a unit `mm`, `cm` or `m`, `spread`
//! for the share of a hold given up to keep loops out of phase). What a
//! choice leaves out comes from the command's own options, then the scenario.

use super::common::PolicyOpts;
use clap::ValueEnum;
use selftrig_runtime::scenario::PolicyKind;
use std::fmt;
use std::str::FromStr;

/// A parsed policy choice; [`PolicyChoice::apply`] lays it over base options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyChoice {
    pub kind: PolicyKind,
    pub interval: Option<usize>,
    pub horizon: Option<usize>,
    pub m_max: Option<usize>,
    pub tol_pos_m: Option<f64>,
    pub spread: Option<f64>,
}

impl PolicyChoice {
    /// A choice of `kind` with no parameters of its own.
    pub fn of(kind: PolicyKind) -> Self {
        Self {
            kind,
            interval: None,
            horizon: None,
            m_max: None,
            tol_pos_m: None,
            spread: None,
        }
    }

    /// `base` with this choice's kind and parameters on top.
    pub fn apply(&self, base: &PolicyOpts) -> PolicyOpts {
        let mut o = base.clone();
        o.policy = Some(self.kind);
        o.interval = self.interval.or(o.interval);
        o.horizon = self.horizon.or(o.horizon);
        o.design.m_max = self.m_max.or(o.design.m_max);
        o.tol_pos = self.tol_pos_m.or(o.tol_pos);
        o.spread = self.spread.or(o.spread);
        o
    }
}

fn parse_count(key: &str, v: &str) -> Result<usize, String> {
    v.parse()
        .map_err(|_| format!("policy parameter {key}={v}: not a whole number of ticks"))
}

/// A length with a unit (`0.5mm`, `2cm`, `0.004m`), in metres.
fn parse_length(key: &str, v: &str) -> Result<f64, String> {
    let (num, scale) = if let Some(n) = v.strip_suffix("mm") {
        (n, 1e-3)
    } else if let Some(n) = v.strip_suffix("cm") {
        (n, 1e-2)
    } else if let Some(n) = v.strip_suffix('m') {
        (n, 1.0)
    } else {
        return Err(format!(
            "policy parameter {key}={v}: give a unit, e.g. {key}=0.5mm, {key}=2cm or {key}=0.004m"
        ));
    };
    match num.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x * scale),
        _ => Err(format!("policy parameter {key}={v}: not a positive, finite length")),
    }
}

/// A share of a hold, `0..=MAX_SPREAD_SHARE`.
fn parse_share(key: &str, v: &str) -> Result<f64, String> {
    let max = selftrig_runtime::policy::MAX_SPREAD_SHARE;
    match v.parse::<f64>() {
        Ok(x) if (0.0..=max).contains(&x) => Ok(x),
        _ => Err(format!(
            "policy parameter {key}={v}: not a share in 0..={max} of the hold"
        )),
    }
}

impl FromStr for PolicyChoice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let mut parts = s.split(':');
        let name = parts.next().unwrap_or_default();
        let kind = PolicyKind::from_str(name, true).map_err(|_| {
            let known: Vec<_> = PolicyKind::value_variants().iter().map(|k| k.name()).collect();
            format!("unknown policy `{name}` in `{s}` (known: {})", known.join(", "))
        })?;
        let mut c = PolicyChoice::of(kind);
        for p in parts {
            match p.split_once('=') {
                None if kind == PolicyKind::Periodic && c.interval.is_none() => {
                    c.interval = Some(parse_count("interval", p)?)
                }
                None => {
                    return Err(format!(
                        "policy `{s}`: `{p}` is not KEY=VALUE (keys: interval, horizon, m-max, tol, spread)"
                    ))
                }
                Some(("interval", v)) => c.interval = Some(parse_count("interval", v)?),
                Some(("horizon", v)) => c.horizon = Some(parse_count("horizon", v)?),
                Some(("m-max", v)) => c.m_max = Some(parse_count("m-max", v)?),
                Some(("tol", v)) => c.tol_pos_m = Some(parse_length("tol", v)?),
                Some(("spread", v)) => c.spread = Some(parse_share("spread", v)?),
                Some((k, _)) => {
                    return Err(format!(
                        "policy `{s}`: unknown parameter `{k}` (keys: interval, horizon, m-max, tol, spread)"
                    ))
                }
            }
        }
        if c.interval.is_some() && kind != PolicyKind::Periodic {
            return Err(format!("policy `{s}`: only periodic takes an interval"));
        }
        Ok(c)
    }
}

impl fmt::Display for PolicyChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.kind.name())?;
        if let Some(i) = self.interval {
            write!(f, ":{i}")?;
        }
        if let Some(h) = self.horizon {
            write!(f, ":horizon={h}")?;
        }
        if let Some(m) = self.m_max {
            write!(f, ":m-max={m}")?;
        }
        if let Some(t) = self.tol_pos_m {
            write!(f, ":tol={}mm", t * 1e3)?;
        }
        if let Some(s) = self.spread {
            write!(f, ":spread={s}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_issue_examples_parse_and_print_back() {
        for s in [
            "periodic:1",
            "periodic:8",
            "periodic:1:horizon=5",
            "adaptive:tol=0.5mm",
            "self-triggered",
            "self-triggered:m-max=20",
            "self-triggered:spread=0.2",
            "adaptive:tol=0.5mm:spread=0.25",
        ] {
            let c: PolicyChoice = s.parse().unwrap();
            assert_eq!(c.to_string(), s);
        }
        let c: PolicyChoice = "adaptive:tol=2cm".parse().unwrap();
        assert!((c.tol_pos_m.unwrap() - 0.02).abs() < 1e-15);
        let c: PolicyChoice = "periodic:interval=4:horizon=10".parse().unwrap();
        assert_eq!((c.interval, c.horizon), (Some(4), Some(10)));
    }

    #[test]
    fn bad_choices_say_what_is_wrong() {
        for (s, says) in [
            ("sometimes", "unknown policy `sometimes`"),
            ("periodic:x", "not a whole number"),
            ("periodic:1:2", "is not KEY=VALUE"),
            ("adaptive:tol=0.5", "give a unit"),
            ("adaptive:tol=-1mm", "positive, finite"),
            ("adaptive:tol=nanmm", "positive, finite"),
            ("adaptive:colour=red", "unknown parameter `colour`"),
            ("adaptive:4", "is not KEY=VALUE"),
            ("self-triggered:interval=4", "only periodic"),
            ("periodic:99999999999999999999999", "not a whole number"),
            ("self-triggered:spread=0.9", "not a share in 0..=0.5"),
            ("self-triggered:spread=-0.1", "not a share"),
            ("self-triggered:spread=NaN", "not a share"),
        ] {
            let e = s.parse::<PolicyChoice>().unwrap_err();
            assert!(e.contains(says), "{s}: {e}");
            assert!(!e.contains('\n'), "{s}: one line: {e}");
        }
    }

    #[test]
    fn a_choice_overrides_only_what_it_names() {
        let base = PolicyOpts {
            interval: Some(3),
            tol_pos: Some(0.004),
            ..Default::default()
        };
        let o = "periodic:1:horizon=5".parse::<PolicyChoice>().unwrap().apply(&base);
        assert_eq!(
            (o.policy, o.interval, o.horizon),
            (Some(PolicyKind::Periodic), Some(1), Some(5))
        );
        assert_eq!(o.tol_pos, Some(0.004));
        let o = "adaptive".parse::<PolicyChoice>().unwrap().apply(&base);
        assert_eq!((o.interval, o.tol_pos, o.horizon), (Some(3), Some(0.004), None));
    }
}
