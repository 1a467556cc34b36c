//! The settings a sweep runs, validated before anything runs.

use super::{Job, SweepArgs};
use crate::cli::common::CliError;
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{PolicyKind, ReferenceKind, Scenario};

/// Every setting to run, validated before anything runs.
pub(super) fn plan(a: &SweepArgs, scenarios: &[Scenario]) -> Result<Vec<Job>, CliError> {
    if a.m_max.is_empty() {
        return Err(CliError::Usage("--m-max needs at least one value".into()));
    }
    let max_interval = a.max_interval.unwrap_or_else(|| *a.m_max.iter().max().unwrap_or(&1));
    let rule = a.rule;
    let mut jobs = Vec::new();
    for (si, s) in scenarios.iter().enumerate() {
        let resolve = |o: PolicyOverrides| -> Result<PolicySpec, CliError> {
            let mut spec = PolicySpec::resolve(s, &PolicyOverrides { rule, ..o })?;
            if spec.reference == ReferenceKind::Cl {
                spec.lambda = None;
            }
            Ok(spec)
        };
        // The paper's test, with or without a floor: every reference setting.
        let references = || {
            let mut out: Vec<(ReferenceKind, Option<f64>)> = Vec::new();
            for r in &a.reference {
                match r {
                    ReferenceKind::Cl => out.push((ReferenceKind::Cl, None)),
                    ReferenceKind::Exp => out.extend(a.lambda.iter().map(|l| (ReferenceKind::Exp, Some(*l)))),
                }
            }
            out
        };
        let mut seen_kinds = Vec::new();
        for p in &a.policies {
            let kind = *p;
            if kind == PolicyKind::Periodic || seen_kinds.contains(&kind) {
                continue;
            }
            seen_kinds.push(kind);
            for &m in &a.m_max {
                let base = PolicyOverrides {
                    kind: Some(kind),
                    m_max: Some(m),
                    ..Default::default()
                };
                match kind {
                    PolicyKind::SelfTriggered => {
                        for (r, l) in references() {
                            let spec = resolve(PolicyOverrides {
                                reference: Some(r),
                                lambda: l,
                                ..base
                            })?;
                            jobs.push(Job { scenario: si, spec });
                        }
                    }
                    PolicyKind::AbsoluteFloor => {
                        for (r, l) in references() {
                            for &v in &a.v_floor {
                                let spec = resolve(PolicyOverrides {
                                    reference: Some(r),
                                    lambda: l,
                                    v_floor: Some(v),
                                    ..base
                                })?;
                                jobs.push(Job { scenario: si, spec });
                            }
                        }
                    }
                    PolicyKind::DriftRate | PolicyKind::Adaptive => {
                        for &tp in &a.tol_pos {
                            for &ta in &a.tol_att {
                                for &mem in &a.drift_memory {
                                    let spec = resolve(PolicyOverrides {
                                        tol_pos_m: Some(tp),
                                        tol_att_rad: Some(ta),
                                        drift_memory_s: Some(mem),
                                        ..base
                                    })?;
                                    jobs.push(Job { scenario: si, spec });
                                }
                            }
                        }
                    }
                    PolicyKind::Periodic => unreachable!("skipped above"),
                }
            }
        }
        for n in 1..=max_interval {
            let spec = resolve(PolicyOverrides {
                kind: Some(PolicyKind::Periodic),
                interval_ticks: Some(n),
                ..Default::default()
            })?;
            jobs.push(Job { scenario: si, spec });
        }
    }
    Ok(jobs)
}
