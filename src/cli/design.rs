//! `selftrig design` and `selftrig decide`: the self-trigger's linear design
//! and its decisions on given error vectors.

use super::common::{CliError, DesignOpts, ScenarioArg};
use clap::Args;
use selftrig_runtime::policy::{PolicyOverrides, PolicySpec};
use selftrig_runtime::scenario::{PolicyKind, ReferenceKind, RuleKind, Scenario, DEFAULT_SCENARIO};
use selftrig_scheduler::{degeneracy, Rule, TriggerTable};
use serde_json::json;
use std::io::Read;
use std::process::ExitCode;

#[derive(Debug, Clone, Args)]
pub struct DesignArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    #[command(flatten)]
    pub design: DesignOpts,
    /// Print one JSON object (keys P2, lambda_o, lambda, reference, m_max,
    /// dt_s, tau_min_star_s, poles, degenerate).
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Args)]
#[command(
    after_help = "Example:\n  echo '[[0.01,0,0,0,0,0,0.02,0,0,0,0,0]]' | selftrig decide --reference cl --m-max 10 --json"
)]
pub struct DecideArgs {
    #[command(flatten)]
    pub design: DesignOpts,
    /// How m_k is read off the sigma sequence [default: first].
    #[arg(long, value_enum)]
    pub rule: Option<RuleKind>,
    /// Print {"m": [...]} (the only output format; accepted for scripts).
    #[arg(long)]
    pub json: bool,
}

fn resolve(scenario: &Scenario, d: &DesignOpts, rule: Option<RuleKind>) -> Result<PolicySpec, CliError> {
    let o = PolicyOverrides {
        kind: Some(PolicyKind::SelfTriggered),
        reference: d.reference,
        lambda: d.lambda,
        m_max: d.m_max,
        rule,
        interval_ticks: None,
        ..Default::default()
    };
    // A cl reference ignores the scenario's lambda; only exp uses it.
    let mut spec = PolicySpec::resolve(scenario, &o)?;
    if spec.reference == ReferenceKind::Cl {
        spec.lambda = None;
    }
    Ok(spec)
}

/// Tell the user, once, when the chosen design makes every m_k equal M_max.
pub fn warn_if_degenerate(scenario: &Scenario, policy: &PolicySpec) -> Result<(), CliError> {
    if policy.kind != PolicyKind::SelfTriggered {
        return Ok(());
    }
    let design = policy.design(scenario)?;
    let d = degeneracy(&design, policy.scheduler_reference(), policy.m_max);
    if d.is_degenerate() {
        eprintln!("warning: {}", d.explanation());
    }
    Ok(())
}

pub fn run_design(a: DesignArgs) -> Result<ExitCode, CliError> {
    let scenario = Scenario::load(&a.scenario.scenario)?;
    let spec = resolve(&scenario, &a.design, None)?;
    let design = spec.design(&scenario)?;
    let reference = spec.scheduler_reference();
    let deg = degeneracy(&design, reference, spec.m_max);
    let p2 = design.p2();
    let poles = design.poles();
    if a.json {
        let v = json!({
            "P2": [[p2[(0, 0)], p2[(0, 1)]], [p2[(1, 0)], p2[(1, 1)]]],
            "lambda_o": design.lambda_o(),
            "lambda": reference.lambda(),
            "reference": reference.name(),
            "m_max": spec.m_max,
            "dt_s": design.dt(),
            "tau_min_star_s": deg.tau_min_star,
            "poles": [[poles[0].0, poles[0].1], [poles[1].0, poles[1].1]],
            "degenerate": deg.is_degenerate(),
            "gains": design.k(),
            "scenario": scenario.name,
        });
        println!("{}", serde_json::to_string_pretty(&v).expect("json"));
    } else {
        println!(
            "scenario {}  K = {:?}  dT = {} ms",
            scenario.name,
            design.k(),
            design.dt() * 1e3
        );
        println!(
            "P2 = [[{:.7}, {:.7}], [{:.7}, {:.7}]]",
            p2[(0, 0)],
            p2[(0, 1)],
            p2[(1, 0)],
            p2[(1, 1)]
        );
        println!(
            "poles = {:.4} {:+.4}j, {:.4} {:+.4}j",
            poles[0].0, poles[0].1, poles[1].0, poles[1].1
        );
        println!(
            "lambda_o = {:.6} 1/s (decay rate of V the continuous loop guarantees)",
            design.lambda_o()
        );
        println!(
            "reference = {reference}  M_max = {} ({} ms)",
            spec.m_max,
            spec.m_max as f64 * design.dt() * 1e3
        );
        match deg.tau_min_star {
            Some(t) => println!("tau_min* = {t:.4} s ({:.1} ticks)", t / design.dt()),
            None => println!("tau_min* = none within {} s", selftrig_scheduler::TAU_HORIZON),
        }
        if deg.is_degenerate() {
            println!("DEGENERATE: {}", deg.explanation());
        }
    }
    Ok(ExitCode::SUCCESS)
}

pub fn run_decide(a: DecideArgs) -> Result<ExitCode, CliError> {
    let scenario = Scenario::load(DEFAULT_SCENARIO)?;
    let spec = resolve(&scenario, &a.design, a.rule)?;
    let design = spec.design(&scenario)?;
    let table = TriggerTable::new(&design, spec.scheduler_reference(), spec.m_max)
        .map_err(selftrig_runtime::policy::PolicyError::from)?;
    let rule: Rule = spec.rule.into();
    let mut input = String::new();
    std::io::stdin()
        .read_to_string(&mut input)
        .map_err(CliError::io("reading stdin"))?;
    let xis: Vec<Vec<f64>> = serde_json::from_str(&input)
        .map_err(|e| CliError::Usage(format!("stdin: expected a JSON array of 12-float arrays: {e}")))?;
    let mut ms = Vec::with_capacity(xis.len());
    for (i, xi) in xis.iter().enumerate() {
        let xi: [f64; 12] = xi
            .as_slice()
            .try_into()
            .map_err(|_| CliError::Usage(format!("stdin: entry {i} has {} numbers, expected 12", xi.len())))?;
        if xi.iter().any(|v| !v.is_finite()) {
            return Err(CliError::Usage(format!("stdin: entry {i} is not finite")));
        }
        ms.push(table.decide(&xi, rule).m);
    }
    println!("{}", json!({ "m": ms }));
    Ok(ExitCode::SUCCESS)
}
