//! The designed reference `V_b` the predicted `V` is compared with, and the
//! rule that turns the predicted `sigma_i` into a hold length.
//!
//! Text forms (for CLIs and config files):
//! - [`Reference`]: `"cl"` or `"exp:<lambda>"` (e.g. `"exp:3"`). A bare
//!   `"exp"` is rejected because the rate is not part of the name; callers
//!   that take the rate from a separate option parse a [`ReferenceKind`]
//!   (`"exp"` / `"cl"`) and call [`ReferenceKind::with_lambda`].
//! - [`Rule`]: `"first"` (default) or `"literal"`.

use std::fmt;
use std::str::FromStr;
use thiserror::Error;

/// Designed reference for `V` over the hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reference {
    /// `V_b(i) = V(xi_k) exp(-lambda i dT)`; `lambda` is a rate of `V`
    /// (the paper's eq. 29 writes `exp(-2 lambda tau)`, i.e. half this).
    Exp {
        /// Decay rate of `V` in 1/s.
        lambda: f64,
    },
    /// Eq. (25) literally: `V_b(i) = xi_k^T e^(Acl^T s) P e^(Acl s) xi_k`,
    /// `s = i dT`, i.e. what the continuous loop would have achieved.
    ClosedLoop,
}

impl Reference {
    /// Short name: `"exp"` or `"cl"`.
    pub fn name(&self) -> &'static str {
        self.kind().name()
    }

    /// The kind without its parameter.
    pub fn kind(&self) -> ReferenceKind {
        match self {
            Reference::Exp { .. } => ReferenceKind::Exp,
            Reference::ClosedLoop => ReferenceKind::ClosedLoop,
        }
    }

    /// `Some(lambda)` for the exp reference.
    pub fn lambda(&self) -> Option<f64> {
        match self {
            Reference::Exp { lambda } => Some(*lambda),
            Reference::ClosedLoop => None,
        }
    }
}

impl fmt::Display for Reference {
    /// `"cl"` or `"exp:<lambda>"`, which [`FromStr`] reads back.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reference::Exp { lambda } => write!(f, "exp:{lambda}"),
            Reference::ClosedLoop => f.write_str("cl"),
        }
    }
}

/// Errors from parsing a [`Reference`] or [`ReferenceKind`].
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ParseReferenceError {
    /// Neither `exp` nor `cl`.
    #[error("unknown reference {0:?} (expected \"cl\" or \"exp:<lambda>\")")]
    Unknown(String),
    /// `exp` without `:<lambda>`.
    #[error("reference \"exp\" needs its rate: write \"exp:<lambda>\", e.g. \"exp:3\"")]
    MissingLambda,
    /// The rate after `exp:` is not a number.
    #[error("bad rate in exp reference: {0:?}")]
    BadLambda(String),
}

impl FromStr for Reference {
    type Err = ParseReferenceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        if let Some(rest) = s.strip_prefix("exp:") {
            let lambda: f64 = rest
                .trim()
                .parse()
                .map_err(|_| ParseReferenceError::BadLambda(rest.to_string()))?;
            return Ok(Reference::Exp { lambda });
        }
        match s.parse::<ReferenceKind>()? {
            ReferenceKind::ClosedLoop => Ok(Reference::ClosedLoop),
            ReferenceKind::Exp => Err(ParseReferenceError::MissingLambda),
        }
    }
}

/// [`Reference`] without its parameter, for CLIs that take `lambda` apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReferenceKind {
    /// `"exp"`.
    Exp,
    /// `"cl"`.
    ClosedLoop,
}

impl ReferenceKind {
    /// `"exp"` or `"cl"`.
    pub fn name(&self) -> &'static str {
        match self {
            ReferenceKind::Exp => "exp",
            ReferenceKind::ClosedLoop => "cl",
        }
    }

    /// Full reference; `lambda` is ignored for `cl`.
    pub fn with_lambda(self, lambda: f64) -> Reference {
        match self {
            ReferenceKind::Exp => Reference::Exp { lambda },
            ReferenceKind::ClosedLoop => Reference::ClosedLoop,
        }
    }
}

impl fmt::Display for ReferenceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ReferenceKind {
    type Err = ParseReferenceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "exp" => Ok(ReferenceKind::Exp),
            "cl" => Ok(ReferenceKind::ClosedLoop),
            other => Err(ParseReferenceError::Unknown(other.to_string())),
        }
    }
}

/// How the predicted `sigma_1..sigma_M_max` become the hold `m_k`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Rule {
    /// Largest `i <= M_max` with `sigma_j <= 0` for every `1 <= j <= i`,
    /// at least 1: the hold never crosses a predicted violation.
    #[default]
    First,
    /// Eq. (27) as printed: `max{i <= M_max : sigma_i <= 0}`, 1 if none.
    /// It may hold through a predicted violation.
    Literal,
}

impl Rule {
    /// `"first"` or `"literal"`.
    pub fn name(&self) -> &'static str {
        match self {
            Rule::First => "first",
            Rule::Literal => "literal",
        }
    }
}

impl fmt::Display for Rule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Error from parsing a [`Rule`].
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown rule {0:?} (expected \"first\" or \"literal\")")]
pub struct ParseRuleError(pub String);

impl FromStr for Rule {
    type Err = ParseRuleError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "first" => Ok(Rule::First),
            "literal" => Ok(Rule::Literal),
            other => Err(ParseRuleError(other.to_string())),
        }
    }
}
