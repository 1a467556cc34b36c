//! `--link` and `--site`: the checks a two-site run needs before anything
//! starts, the ground's side of a two-machine run, and the bridge node's
//! entry point (`selftrig node bridge`).

use super::common::CliError;
use clap::{Args, Subcommand};
use selftrig_runtime::ipc::{Clock, Role, WaitMode};
use selftrig_runtime::launch::{Fault, FaultKind};
use selftrig_runtime::link::auth::LinkKey;
use selftrig_runtime::link::{LinkRate, LinkSpec, RemoteSite, Site};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `--site`: this machine as one end of a two-machine graph.
#[derive(Debug, Clone, Default, Args)]
pub struct SiteArgs {
    /// Run one site of a graph that spans two machines over Zenoh: start
    /// `--site vehicle --zenoh-listen tcp/0.0.0.0:7447` on the vehicle and
    /// `--site ground --zenoh-connect tcp/VEHICLE:7447` on the other; the
    /// vehicle offers its run (scenario, policy, duration), the ground
    /// joins it, and the vehicle's run directory gets the merged
    /// summary.json. One policy per run (wall clock, `--features link`).
    #[arg(long, value_enum, value_name = "SITE")]
    pub site: Option<Site>,
    /// Zenoh endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long, value_name = "tcp/HOST:PORT", requires = "site")]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.2:7447.
    #[arg(long, value_name = "tcp/HOST:PORT", requires = "site")]
    pub zenoh_connect: Vec<String>,
    /// How long to wait for the other site, s (its user may start it later).
    #[arg(long, value_name = "S", default_value_t = 120.0, requires = "site")]
    pub zenoh_wait_s: f64,
    /// The link's secret key, the same file on both machines (write one
    /// with `selftrig link keygen FILE`, mode 0600): every frame and
    /// handshake message is authenticated with it. Required with --site.
    #[arg(long, value_name = "FILE", requires = "site")]
    pub link_key: Option<PathBuf>,
}

/// `selftrig link ...`.
#[derive(Debug, Subcommand)]
pub enum LinkCommand {
    /// Write a fresh link key to FILE (mode 0600; never over an existing
    /// file); copy it to the other machine and pass it to both as --link-key.
    Keygen {
        /// Where to write it.
        file: PathBuf,
    },
}

/// `selftrig link keygen FILE`.
pub fn run_link_command(c: LinkCommand) -> Result<ExitCode, CliError> {
    match c {
        LinkCommand::Keygen { file } => {
            LinkKey::write_new(&file).map_err(|e| CliError::Usage(e.to_string()))?;
            println!(
                "wrote a {}-byte link key to {} (mode 0600): copy it to the other machine, pass --link-key {} to both",
                selftrig_runtime::link::auth::KEY_LEN,
                file.display(),
                file.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// A launch error as the CLI reports it: a bad link key is bad input (exit 2).
pub fn launch_error(e: selftrig_runtime::launch::LaunchError) -> CliError {
    match e {
        selftrig_runtime::launch::LaunchError::LinkKey(why) => CliError::Usage(why),
        e => CliError::Run(e.to_string()),
    }
}

/// Only Zenoh's TCP transport is built in: `tcp/HOST:PORT`.
fn check_endpoint(flag: &str, e: &str) -> Result<(), CliError> {
    let bad = || {
        CliError::Usage(format!(
            "{flag} {e:?}: expected tcp/HOST:PORT, e.g. tcp/0.0.0.0:7447 (this build has Zenoh's TCP transport only)"
        ))
    };
    let addr = e.strip_prefix("tcp/").ok_or_else(bad)?;
    let (host, port) = addr.rsplit_once(':').ok_or_else(bad)?;
    if host.is_empty() || port.parse::<u16>().map_or(true, |p| p == 0) {
        return Err(bad());
    }
    Ok(())
}

/// `--link RATE` or `--site ...` as one spec, checked.
pub fn link_spec(rate: Option<LinkRate>, a: &SiteArgs) -> Result<Option<LinkSpec>, CliError> {
    let Some(site) = a.site else {
        return Ok(rate.map(LinkSpec::Shaped));
    };
    if a.zenoh_listen.is_empty() && a.zenoh_connect.is_empty() {
        return Err(CliError::Usage(format!(
            "--site {} needs where to meet the other site: --zenoh-listen tcp/0.0.0.0:7447 or --zenoh-connect tcp/HOST:7447",
            site.name()
        )));
    }
    for e in &a.zenoh_listen {
        check_endpoint("--zenoh-listen", e)?;
    }
    for e in &a.zenoh_connect {
        check_endpoint("--zenoh-connect", e)?;
    }
    if !(a.zenoh_wait_s.is_finite() && (1.0..=86_400.0).contains(&a.zenoh_wait_s)) {
        return Err(CliError::Usage(format!(
            "--zenoh-wait-s {}: must be between 1 and 86400 s",
            a.zenoh_wait_s
        )));
    }
    Ok(Some(LinkSpec::Remote(RemoteSite {
        site,
        listen: a.zenoh_listen.clone(),
        connect: a.zenoh_connect.clone(),
        wait_s: a.zenoh_wait_s,
        // Checked by `check_key`, after the other flags.
        key_file: a.link_key.clone().unwrap_or_default(),
    })))
}

/// Never a silent unauthenticated run: `--site` needs a usable key file.
fn check_key(r: &RemoteSite) -> Result<(), CliError> {
    if r.key_file.as_os_str().is_empty() {
        return Err(CliError::Usage(format!(
            "--site {} needs --link-key FILE (the same file on both machines; write one with `selftrig link keygen FILE`)",
            r.site.name()
        )));
    }
    LinkKey::load(&r.key_file)
        .map(drop)
        .map_err(|e| CliError::Usage(e.to_string()))
}

/// The faults a site can inject: its own nodes' and its own bridge's.
fn check_site_faults(r: &RemoteSite, faults: &[Fault]) -> Result<(), CliError> {
    for f in faults {
        let here = match f.kind {
            FaultKind::Kill { node } => Site::of(node) == r.site,
            FaultKind::StallController { .. } | FaultKind::DropCommand => Site::of(Role::Controller) == r.site,
            FaultKind::NanSample => Site::of(Role::Sampler) == r.site,
            FaultKind::KillBridge { site } => site == r.site,
            FaultKind::LinkDown { .. } => {
                return Err(CliError::Usage(format!(
                    "--inject {}: across two machines there is no veth of ours to take down (use --link RATE on one machine)",
                    f.kind.label()
                )))
            }
        };
        if !here {
            return Err(CliError::Usage(format!(
                "--inject {}: not on this site ({}); inject it on the other machine",
                f.kind.label(),
                r.site.name()
            )));
        }
    }
    Ok(())
}

/// Refuse, in one line, a `--link` or `--site` this invocation cannot run.
pub fn check(link: Option<&LinkSpec>, clock: Clock, wait: WaitMode, faults: &[Fault]) -> Result<(), CliError> {
    let Some(link) = link else {
        return match faults
            .iter()
            .find(|f| matches!(f.kind, FaultKind::LinkDown { .. } | FaultKind::KillBridge { .. }))
        {
            Some(f) => Err(CliError::Usage(format!(
                "--inject {}: there is no link to take down (and no bridge) without --link RATE",
                f.kind.label()
            ))),
            None => Ok(()),
        };
    };
    if clock == Clock::Sim {
        return Err(CliError::Usage(
            "--link and --site run in wall clock only: the bridges forward in real time (drop --clock sim)".into(),
        ));
    }
    if wait == WaitMode::Busy {
        // A bridge matches its site's wait mode: with busy sampler and
        // controller, three more threads would spin on a 2-core machine.
        return Err(CliError::Usage(
            "--link and --site run with --wait block only: the bridges would busy-poll too".into(),
        ));
    }
    if !cfg!(feature = "link") {
        return Err(CliError::Usage(
            "--link and --site need a build with the link feature: cargo build --release --features link".into(),
        ));
    }
    match link {
        LinkSpec::Shaped(_) => selftrig_runtime::link::netns::preflight().map_err(|e| CliError::Usage(e.to_string())),
        LinkSpec::Remote(r) => {
            check_site_faults(r, faults)?;
            // A ground's key is checked after its other flags (run_ground).
            if r.site == Site::Vehicle {
                check_key(r)?;
            }
            Ok(())
        }
    }
}

/// What a ground may not be told: the vehicle decides the run.
fn ground_override(a: &super::run::RunArgs) -> Option<&'static str> {
    let c = &a.closed_loop;
    let p = &c.policy;
    [
        (p.policy.is_some(), "--policy"),
        (p.interval.is_some(), "--interval"),
        (p.rule.is_some(), "--rule"),
        (p.tol_pos.is_some() || p.tol_att.is_some(), "--tol-pos/--tol-att"),
        (c.duration.is_some(), "--duration"),
        (c.control.actuation.is_some(), "--actuation"),
        (c.control.design.is_some(), "--design"),
        (c.loops.loops.is_some(), "--loops"),
        (
            c.scenario.scenario != selftrig_runtime::scenario::DEFAULT_SCENARIO,
            "--scenario",
        ),
    ]
    .into_iter()
    .find_map(|(given, flag)| given.then_some(flag))
}

/// `selftrig run --site ground`: join the vehicle's run, serve it, print
/// what this site did.
pub fn run_ground(a: &super::run::RunArgs, remote: RemoteSite) -> Result<ExitCode, CliError> {
    use selftrig_runtime::launch::{launch_ground, GroundSpec, Observer};
    if let Some(flag) = ground_override(a) {
        return Err(CliError::Usage(format!(
            "--site ground takes scenario, policy and duration from the vehicle's offer: drop {flag} (give it to the vehicle)"
        )));
    }
    check_key(&remote)?;
    let exe = std::env::current_exe().map_err(CliError::io("locating the selftrig binary"))?;
    let out_dir = a
        .out
        .clone()
        .unwrap_or_else(|| super::common::default_out_dir("ground"));
    let spec = GroundSpec {
        remote: remote.clone(),
        out_dir: out_dir.clone(),
        exe,
        faults: a.inject.clone(),
    };
    let rt = |scenario: &selftrig_runtime::scenario::Scenario, wait: WaitMode| {
        super::run::rt_requests_for(&a.rt, &scenario.graph, Clock::Wall, wait).map_err(|e| e.to_string())
    };
    struct Spinner(indicatif::ProgressBar);
    impl Observer for Spinner {
        fn poll(&mut self, s: &selftrig_runtime::launch::GraphStatus) -> Result<(), String> {
            self.0
                .set_message(format!("serving the vehicle's run {}: {:.1} s", s.run_id, s.elapsed_s));
            Ok(())
        }
    }
    let bar = if a.json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new_spinner()
    };
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    let peer = remote
        .listen
        .iter()
        .chain(&remote.connect)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    bar.set_message(format!("ground: waiting for the vehicle's offer ({peer})"));
    let out = launch_ground(&spec, &rt, &mut Spinner(bar.clone())).map_err(|e| {
        bar.abandon();
        launch_error(e)
    })?;
    bar.finish_and_clear();
    let ground = out.link.bridges.get("ground");
    let clock = ground.and_then(|b| b.clock_offset);
    if a.json {
        let j = serde_json::json!({
            "run_id": out.run_id,
            "scenario": out.scenario.name,
            "policy": out.policy.label(),
            "controller": out.controller,
            "bridge": ground,
            "restarts": out.restarts,
            "run_dir": out_dir,
        });
        println!("{}", serde_json::to_string_pretty(&j).expect("serialisable"));
        return Ok(ExitCode::SUCCESS);
    }
    let c = &out.controller;
    println!(
        "ground site of run {} ({}, {}): {} activations, controller CPU {:.3} s, {} deadline misses",
        out.run_id,
        out.scenario.name,
        out.policy.label(),
        c.activations,
        c.usage.cpu_s,
        c.deadline_misses
    );
    if let Some(k) = clock {
        println!(
            "clocks: ground = vehicle {:+.3} ms, within {:.3} ms (shortest of {} probes)",
            k.offset_ns as f64 * 1e-6,
            k.rtt_ns as f64 * 0.5e-6,
            k.probes
        );
    }
    if let Some(b) = ground {
        for (name, st) in &b.streams {
            println!("  {name:<9} {:>7} frames {:>9} B", st.frames, st.frame_bytes);
        }
        for f in &b.peer_failures {
            println!("warning: {f}");
        }
    }
    println!(
        "merged summary: in the vehicle's run directory; this site's records: {}",
        out_dir.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `selftrig node bridge --config FILE`.
#[cfg(feature = "link")]
pub fn bridge_node(config: &Path) -> Result<ExitCode, CliError> {
    use selftrig_runtime::link::BridgeError;
    selftrig_runtime::link::bridge_main(config).map_err(|e| match e {
        // Exit 2: the launcher reports this line as bad input.
        BridgeError::Key(why) => CliError::Usage(why),
        e => CliError::Run(format!("bridge node: {e}")),
    })?;
    Ok(ExitCode::SUCCESS)
}

/// `selftrig node bridge` in a build without the link feature.
#[cfg(not(feature = "link"))]
pub fn bridge_node(_config: &Path) -> Result<ExitCode, CliError> {
    Err(CliError::Usage(
        "the bridge node needs a build with the link feature: cargo build --release --features link".into(),
    ))
}
