//! Command-line interface: argument definitions and dispatch. Each subcommand
//! lives in its own module; shared options live in `common`.

mod bench;
mod common;
mod design;
mod eval;
mod link;
mod node;
mod policy_choice;
mod replay;
mod report;
mod run;
mod scenario_cmd;
mod sim;
mod soak;
mod sweep;
mod what_if;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

pub use common::CliError;

const ABOUT: &str = "Self-triggered INDI control of a fully actuated multirotor, \
as plant, sensor-sampler and controller processes over iceoryx2 shared memory.";

const LONG_ABOUT: &str = "\
Self-triggered INDI control of a fully actuated multirotor.

The controller decides at every sensor sample how many 2 ms ticks it may run
open-loop (the paper's Lyapunov self-trigger) and tells the sampler when to
read next; between samples nothing is sent.

Start here:
  selftrig                          the main job: the process graph in real time,
                                    self-triggered vs periodic, with a comparison
  selftrig sim                      closed loop in one process, default scenario
  selftrig sim --policy periodic    the 2 ms periodic baseline
  selftrig design                   the trigger's linear design and Zeno bound
  selftrig report runs/run-*        compare runs: savings against both baselines, plots
  selftrig sweep                    every policy setting against the periodic curve
  selftrig eval                     held-out test seeds: samples saved at equal error
  selftrig run --inject kill:controller@5s       a fault, supervised and recovered
  selftrig scenario show paper-helix > my.toml   a scenario to edit";

#[derive(Debug, Parser)]
#[command(name = "selftrig", version, about = ABOUT, long_about = LONG_ABOUT)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Launch plant, sampler and controller as three processes over iceoryx2.
    Run(run::RunArgs),
    /// Run the closed loop in one process, deterministically (sim clock).
    Sim(sim::SimArgs),
    /// Print the self-trigger's linear design: P2, lambda_o, poles, tau_min*.
    Design(design::DesignArgs),
    /// Sweep every policy setting and the periodic curve (sim clock, all cores):
    /// CSV, Pareto plots, and each policy's standing at equal sampling rate.
    Sweep(sweep::SweepArgs),
    /// Held-out evaluation: every policy against the whole periodic curve on
    /// generated scenario families, by the equal-error sample ratio (CSV, plots).
    Eval(eval::EvalArgs),
    /// Decide m_k for error vectors read as JSON from stdin.
    Decide(design::DecideArgs),
    /// List, show or check scenarios.
    #[command(subcommand)]
    Scenario(scenario_cmd::ScenarioCommand),
    /// Measure the hot paths: trigger decision, simulated run, graph latency against raw iceoryx2.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Compare finished runs: one table (savings vs both baselines) and plots.
    Report(report::ReportArgs),
    /// Fly a recorded run again in process and compare it with its record:
    /// `identical`, or the first divergence.
    Replay(replay::ReplayArgs),
    /// Run the graph for a long time (optionally under random faults) and check its health.
    Soak(soak::SoakArgs),
    /// The two-site link's tools (`link keygen FILE`).
    #[command(subcommand)]
    Link(link::LinkCommand),
    /// One node of the graph (started by `selftrig run`).
    #[command(hide = true)]
    Node(node::NodeArgs),
}

/// Commands that only print may die quietly of SIGPIPE (`selftrig design |
/// head`), as Unix tools do; commands that talk to node processes over pipes
/// keep it ignored so a dead child is an error to handle, not a dead launcher.
fn quiet_on_broken_pipe(command: &Option<Command>) {
    let prints_only = matches!(
        command,
        Some(
            Command::Sim(_)
                | Command::Design(_)
                | Command::Decide(_)
                | Command::Scenario(_)
                | Command::Report(_)
                | Command::Replay(_)
                | Command::Sweep(_)
                | Command::Eval(_)
        )
    );
    if prints_only {
        // SAFETY: restoring the default disposition of one signal at start-up, before any thread exists.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
}

pub fn dispatch(cli: Cli) -> Result<ExitCode, CliError> {
    quiet_on_broken_pipe(&cli.command);
    match cli.command {
        Some(Command::Run(a)) => run::run(a),
        Some(Command::Node(a)) => node::run(a),
        Some(Command::Soak(a)) => soak::run(a),
        Some(Command::Sim(a)) => sim::run(a),
        Some(Command::Sweep(a)) => sweep::run(a),
        Some(Command::Eval(a)) => eval::run(a),
        Some(Command::Design(a)) => design::run_design(a),
        Some(Command::Decide(a)) => design::run_decide(a),
        Some(Command::Scenario(c)) => scenario_cmd::run(c),
        Some(Command::Bench(c)) => bench::run(c),
        Some(Command::Report(a)) => report::run(a),
        Some(Command::Link(c)) => link::run_link_command(c),
        Some(Command::Replay(a)) => replay::run(a),
        None => run::run(run::RunArgs::main_job()),
    }
}
