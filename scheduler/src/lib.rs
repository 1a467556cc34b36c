//! Self-triggered sampling for the six decoupled double-integrator error
//! channels of the INDI loop (section 5 of the paper; docs/design.md, "The self-triggered test").
//!
//! Pure math: no I/O, clocks, threads or allocation in [`TriggerTable::decide`].
//!
//! - [`LinearDesign`]: gain, `P2`, `lambda_o`, `M_a = expm(H_a dT)`.
//! - [`TriggerTable`]: the reduced test (three multiply-adds per horizon step).
//! - [`LiteralKronecker`]: eqs. (24)-(26) verbatim, for verification only.
//! - [`tau_min_star`], [`degeneracy`]: the Zeno bound and what it implies.
//! - [`TriggerPolicy`]: the seam the runtime uses ([`SelfTriggered`], [`Periodic`],
//!   and beyond the paper [`DriftRate`], [`AbsoluteFloor`] and [`Adaptive`]).
//!
//! ```
//! use selftrig_scheduler::{LinearDesign, Reference, Rule, TriggerTable, degeneracy};
//!
//! let design = LinearDesign::new([-6.3, -5.0], 0.002)?;
//! let table = TriggerTable::new(&design, Reference::ClosedLoop, 10)?;
//!
//! // xi = [e1, e1_dot, ..., e6, e6_dot]
//! let mut xi = [0.0; 12];
//! xi[6] = 0.05; // px error 5 cm
//! xi[7] = -0.2; // closing at 0.2 m/s
//! let d = table.decide(&xi, Rule::First);
//! assert!((1..=10).contains(&d.m));
//! assert!(d.v > 0.0);
//!
//! // exp below lambda_o with a short horizon never triggers early: warn.
//! let lambda = 0.8 * design.lambda_o();
//! let deg = degeneracy(&design, Reference::Exp { lambda }, 10);
//! assert!(deg.is_degenerate());
//! println!("{}", deg.explanation());
//! # Ok::<(), selftrig_scheduler::DesignError>(())
//! ```

#![warn(missing_docs)]

pub mod adaptive;
pub mod design;
pub mod drift;
pub mod literal;
pub mod oracle;
pub mod policy;
pub mod reference;
pub mod table;
pub mod workload;
pub mod zeno;

pub use adaptive::Adaptive;
pub use design::{sym2_lambda_max, DesignError, LinearDesign, DEFAULT_DT, DEFAULT_K};
pub use drift::{AbsoluteFloor, DriftRate, DriftRateError};
pub use literal::LiteralKronecker;
pub use policy::{DecisionInput, Periodic, PeriodicError, SelfTriggered, TriggerPolicy};
pub use reference::{ParseReferenceError, ParseRuleError, Reference, ReferenceKind, Rule};
pub use table::{Decision, ErrorSums, TriggerTable};
pub use zeno::{degeneracy, tau_min_star, zeno_matrix, Degeneracy, TAU_HORIZON, TAU_RESOLUTION};

/// Longest hold in ticks any table or policy accepts (the runtime's
/// per-message schedule capacity).
pub const MAX_HORIZON: usize = 64;
