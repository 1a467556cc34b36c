//! The launcher's side of a `--link` run: the namespaces, each site's
//! node config, the two bridge processes (started and made ready before the
//! graph's nodes, stopped after them) and the link's figures for
//! summary.json. Everything it creates it removes again, on every path:
//! [`LinkRun`]'s drop kills the bridges it started (by pid) and its
//! [`NetnsGuard`] deletes the namespaces.

use super::netns::{self, EndCounters, NetnsGuard};
use super::{BridgeConfig, LinkRate, Site};
use crate::clock::now_ns;
use crate::control::FromNode;
use crate::ipc::NodeConfig;
use crate::launch::{LaunchError, LaunchSpec};
use crate::rundir;
use crate::summary::{BridgeReport, BridgeRestart, GraphSummary, LinkDirections, LinkSummary};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Stdio};
use std::sync::mpsc::Receiver;
use std::time::Duration;

/// How long both bridges may take to find each other.
const READY_S: u64 = 40;
/// How long a stopped bridge may take to write its report and exit.
const STOP_GRACE: Duration = Duration::from_secs(5);

struct BridgeProc {
    site: Site,
    /// Its config file (a restart reads the same).
    config: PathBuf,
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<Option<String>>,
    ready: bool,
}

impl BridgeProc {
    fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Close its stdin (a stop), then SIGTERM, then SIGKILL, by its pid.
    fn stop(&mut self) {
        self.stdin.take();
        let start = std::time::Instant::now();
        let mut termed = false;
        while self.alive() {
            if start.elapsed() > STOP_GRACE {
                let _ = self.child.kill();
                break;
            }
            if !termed && start.elapsed() > STOP_GRACE / 2 {
                // SAFETY: signalling a child we spawned and have not reaped.
                unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
                termed = true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.wait();
    }
}

impl Drop for BridgeProc {
    fn drop(&mut self) {
        if self.alive() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// A live link: its namespaces and its bridges. Fields drop in order: the
/// bridges (killed) before the namespaces (deleted).
pub struct LinkRun {
    bridges: Vec<BridgeProc>,
    /// Every bridge pid this run started (leak checks).
    all_pids: Vec<u32>,
    /// Bridges that failed during the run and were started again.
    restarts: Vec<BridgeRestart>,
    exe: PathBuf,
    netns: NetnsGuard,
    rate: LinkRate,
    dir: PathBuf,
    run_id: String,
}

fn link_err(e: impl std::fmt::Display) -> LaunchError {
    LaunchError::Link(e.to_string())
}

impl LinkRun {
    /// Set up the link of `spec` (nothing when it has none): namespaces and
    /// shaping, each site's node config next to `cfg_path` (the run's id
    /// suffixed by the site), and both bridges, returned once each has
    /// found the other.
    pub fn start(
        spec: &LaunchSpec,
        cfg: &NodeConfig,
        cfg_path: &Path,
        run_id: &str,
    ) -> Result<Option<LinkRun>, LaunchError> {
        let Some(rate) = spec.link else { return Ok(None) };
        if spec.clock == crate::ipc::Clock::Sim {
            return Err(link_err("the link runs in wall clock only (drop --clock sim)"));
        }
        if spec.wait == crate::ipc::WaitMode::Busy {
            return Err(link_err(
                "the link runs with --wait block only (the bridges would busy-poll too)",
            ));
        }
        netns::preflight().map_err(link_err)?;
        let guard = NetnsGuard::create(run_id, rate).map_err(link_err)?;
        let mut run = LinkRun {
            bridges: Vec::new(),
            all_pids: Vec::new(),
            restarts: Vec::new(),
            exe: spec.exe.clone(),
            netns: guard,
            rate,
            dir: spec.out_dir.clone(),
            run_id: run_id.to_string(),
        };
        for site in Site::ALL {
            let mut c = cfg.clone();
            c.run_id = site.local_run_id(run_id);
            rundir::write_json(&super::site_config_path(cfg_path, site), &c)?;
        }
        let endpoint = format!("tcp/{}:{}", netns::VEHICLE_ADDR, netns::ZENOH_PORT);
        for site in Site::ALL {
            let bridge = BridgeConfig {
                site,
                run_id: run_id.to_string(),
                local_run_id: site.local_run_id(run_id),
                listen: if site == Site::Vehicle {
                    vec![endpoint.clone()]
                } else {
                    vec![]
                },
                connect: if site == Site::Ground {
                    vec![endpoint.clone()]
                } else {
                    vec![]
                },
                out_dir: spec.out_dir.clone(),
                wait: spec.wait,
            };
            let path = spec.out_dir.join(format!("bridge-config-{}.json", site.name()));
            rundir::write_json(&path, &bridge)?;
            let bridge = run.spawn(site, &path)?;
            run.bridges.push(bridge);
            // Written as soon as a pid exists, so even an interrupted run
            // names what it started.
            run.write_record()?;
        }
        run.await_ready()?;
        Ok(Some(run))
    }

    fn log_path(&self, site: Site) -> PathBuf {
        self.dir.join(format!("bridge-{}.log", site.name()))
    }

    fn spawn(&mut self, site: Site, config: &Path) -> Result<BridgeProc, LaunchError> {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.log_path(site))?;
        let exe = &self.exe;
        let mut child = super::in_netns(self.netns.names().netns(site), exe)
            .args(["node", "bridge", "--config"])
            .arg(config)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log))
            .spawn()
            .map_err(|source| LaunchError::Spawn {
                role: "bridge",
                exe: exe.display().to_string(),
                source,
            })?;
        let rx = crate::control::line_channel(child.stdout.take().expect("piped"));
        let stdin = child.stdin.take();
        self.all_pids.push(child.id());
        Ok(BridgeProc {
            site,
            config: config.to_path_buf(),
            child,
            stdin,
            lines: rx,
            ready: false,
        })
    }

    /// Fault `kill:bridge:<site>`: SIGKILL that site's bridge, by its pid
    /// ([`LinkRun::supervise`] then restarts it).
    pub fn kill_bridge(&mut self, site: Site) {
        if let Some(b) = self.bridges.iter_mut().find(|b| b.site == site) {
            if b.alive() {
                // SAFETY: signalling a child we spawned and have not reaped.
                unsafe { libc::kill(b.child.id() as i32, libc::SIGKILL) };
            }
        }
    }

    /// Watch the bridges while the graph runs, from the supervisor's loop:
    /// a bridge that exited is started again with its config, after
    /// `graph.restart_backoff_s` and a cleanup of its dead iceoryx2 nodes, at
    /// most `graph.max_restarts` times per site (then the run fails). Its
    /// Zenoh session finds the other site's again by itself: the ground's
    /// session keeps retrying its connect endpoint. Returns how many
    /// bridges were restarted now.
    pub fn supervise(&mut self, at_s: f64, graph: &crate::scenario::GraphSection) -> Result<u32, LaunchError> {
        let mut restarted = 0;
        for i in 0..self.bridges.len() {
            let site = self.bridges[i].site;
            while let Ok(Some(line)) = self.bridges[i].lines.try_recv() {
                if FromNode::parse(&line) == Ok(FromNode::Ready) && !self.bridges[i].ready {
                    self.bridges[i].ready = true;
                    if let Some(r) = self.restarts.iter_mut().rev().find(|r| r.site == site) {
                        r.restarted_at_s.get_or_insert(at_s);
                    }
                }
            }
            let Ok(Some(status)) = self.bridges[i].child.try_wait() else {
                continue;
            };
            let reason = format!("exited ({status}){}", rundir::last_log_line(&self.log_path(site)));
            let before = self.restarts.iter().filter(|r| r.site == site).count() as u32;
            if before >= graph.max_restarts {
                return Err(LaunchError::NodeFailed {
                    role: "bridge",
                    detail: format!(
                        "the {} bridge {reason}; gave up after {before} restarts (graph.max_restarts)",
                        site.name()
                    ),
                });
            }
            if graph.restart == crate::scenario::RestartPolicy::Never {
                return Err(LaunchError::NodeFailed {
                    role: "bridge",
                    detail: format!("the {} bridge {reason} (restart policy: never)", site.name()),
                });
            }
            self.restarts.push(BridgeRestart {
                site,
                failed_at_s: at_s,
                reason,
                restarted_at_s: None,
            });
            std::thread::sleep(Duration::from_secs_f64(graph.restart_backoff_s));
            // The dead bridge's iceoryx2 nodes hold a publisher slot on
            // the plant's and sampler's services until they are removed.
            super::super::launch::warn_cleanup(crate::ipc::cleanup_dead_nodes());
            let config = self.bridges[i].config.clone();
            let fresh = self.spawn(site, &config)?;
            self.bridges[i] = fresh;
            self.write_record()?;
            restarted += 1;
        }
        Ok(restarted)
    }

    /// `DIR/link.json`: the namespaces and bridge pids of this run (leak checks).
    fn write_record(&self) -> Result<(), LaunchError> {
        let pids: BTreeMap<&str, u32> = self.bridges.iter().map(|b| (b.site.name(), b.child.id())).collect();
        rundir::write_json(
            &self.dir.join("link.json"),
            &json!({ "run_id": self.run_id, "netns": self.netns.names(), "bridge_pids": pids, "all_bridge_pids": self.all_pids, "rate": self.rate.to_string() }),
        )?;
        Ok(())
    }

    fn await_ready(&mut self) -> Result<(), LaunchError> {
        let until = now_ns() + READY_S * 1_000_000_000;
        while self.bridges.iter().any(|b| !b.ready) {
            if crate::ipc::stop_requested() {
                return Err(LaunchError::Interrupted(self.dir.clone()));
            }
            if now_ns() > until {
                return Err(LaunchError::Timeout {
                    secs: READY_S,
                    what: "the two bridges to connect across the link".into(),
                });
            }
            for i in 0..self.bridges.len() {
                let b = &mut self.bridges[i];
                while let Ok(Some(line)) = b.lines.try_recv() {
                    b.ready |= FromNode::parse(&line) == Ok(FromNode::Ready);
                }
                if let Ok(Some(status)) = b.child.try_wait() {
                    let site = b.site;
                    return Err(LaunchError::NodeFailed {
                        role: "bridge",
                        detail: format!(
                            "the {} bridge exited ({status}) before it was ready{}",
                            site.name(),
                            rundir::last_log_line(&self.log_path(site))
                        ),
                    });
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    /// Stop both bridges (after the graph's nodes are gone), read the link's
    /// counters and the bridges' reports, and remove the namespaces.
    pub fn finish(mut self) -> LinkSummary {
        let mut failures = Vec::new();
        for b in &mut self.bridges {
            // Drain what it printed, so an exit is judged on everything.
            while let Ok(Some(_)) = b.lines.recv_timeout(Duration::from_millis(1)) {}
            if let Ok(Some(status)) = b.child.try_wait() {
                failures.push(format!(
                    "the {} bridge exited ({status}) during the run{}",
                    b.site.name(),
                    rundir::last_log_line(&self.dir.join(format!("bridge-{}.log", b.site.name())))
                ));
            }
            b.stop();
        }
        let ends: BTreeMap<Site, Result<EndCounters, String>> = Site::ALL
            .into_iter()
            .map(|s| (s, self.netns.counters(s).map_err(|e| e.to_string())))
            .collect();
        let mut counted =
            "from the link's creation to the end of the run (the Zenoh session's handshake and keep-alives included)"
                .to_string();
        let end = |s: Site| match &ends[&s] {
            Ok(c) => *c,
            Err(_) => EndCounters::default(),
        };
        for (s, r) in &ends {
            if let Err(e) = r {
                counted.push_str(&format!("; the {} end's counters could not be read: {e}", s.name()));
            }
        }
        let (v, g) = (end(Site::Vehicle), end(Site::Ground));
        let bridges = Site::ALL
            .into_iter()
            .filter_map(|s| {
                let path = self.dir.join(format!("bridge-{}.json", s.name()));
                let text = std::fs::read_to_string(path).ok()?;
                let report: BridgeReport = serde_json::from_str(&text).ok()?;
                Some((s.name().to_string(), report))
            })
            .collect();
        LinkSummary {
            rate_bps: self.rate.bps(),
            rate: self.rate.to_string(),
            bytes: LinkDirections {
                to_ground: v.tx_bytes,
                to_vehicle: g.tx_bytes,
            },
            packets: LinkDirections {
                to_ground: v.tx_packets,
                to_vehicle: g.tx_packets,
            },
            drops: v.qdisc_drops + g.qdisc_drops + v.tx_dropped + g.tx_dropped,
            overlimits: LinkDirections {
                to_ground: v.qdisc_overlimits,
                to_vehicle: g.qdisc_overlimits,
            },
            counted,
            netns: Site::ALL
                .into_iter()
                .map(|s| (s.name().to_string(), self.netns.names().netns(s).to_string()))
                .collect(),
            service_prefixes: Site::ALL
                .into_iter()
                .map(|s| {
                    let id = s.local_run_id(&self.run_id);
                    (
                        s.name().to_string(),
                        crate::ipc::ServiceNames::new(&id).prefix().to_string(),
                    )
                })
                .collect(),
            bridges,
            bridge_pids: self
                .bridges
                .iter()
                .map(|b| (b.site.name().to_string(), b.child.id()))
                .collect(),
            bridge_failures: failures,
            bridge_restarts: std::mem::take(&mut self.restarts),
        }
        // `self` drops here: the bridges are reaped, the namespaces deleted.
    }
}

/// Put a link's figures into a graph run's summary: `link`, the bridges'
/// decode errors under `integrity`, and their `network_*` latency hops.
pub fn attach(summary: &mut GraphSummary, link: LinkSummary) {
    let facts = &mut summary.facts;
    facts.integrity.link_decode_errors = Some(link.decode_errors());
    for b in link.bridges.values() {
        for (hop, p) in &b.network_ns {
            facts.latency_ns.insert(hop.clone(), *p);
        }
    }
    facts.link = Some(link);
}

/// Fault `link-down:<ms>ms`: set the vehicle's veth end down, and up again
/// `ms` later, on a helper thread (the supervisor's loop goes on meanwhile).
/// The address survives; TCP retransmits what was lost once it is up.
pub fn take_link_down(run_id: &str, ms: u64) {
    let names = netns::NetnsNames::of(run_id);
    let set = move |state: &str| {
        let status = std::process::Command::new("ip")
            .args(["-n", &names.vehicle, "link", "set", &names.veth_vehicle, state])
            .status();
        if !matches!(status, Ok(s) if s.success()) {
            eprintln!("warning: link-down fault: `ip link set {state}` failed ({status:?})");
        }
    };
    set("down");
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(ms));
        set("up");
    });
}
