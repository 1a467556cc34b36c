//! The launcher's side of a two-site run: with `--link`, the namespaces,
//! each site's node config and both bridge processes; with `--site`, this
//! machine's config and bridge and the start and end handshake with the
//! other machine. Bridges are started and made ready before the graph's
//! nodes, watched (and restarted) with them, stopped after them; then the
//! link's figures go into summary.json. Everything it creates it removes
//! again, on every path: [`LinkRun`]'s drop kills the bridges it started
//! (by pid) and its [`NetnsGuard`] deletes the namespaces.

use super::netns::{self, EndCounters, NetnsGuard};
use super::{BridgeConfig, LinkSpec, Offer, RemoteBridge, RemoteSite, Site};
use crate::clock::now_ns;
use crate::control::{FromNode, ToNode};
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
    fn send(&mut self, line: ToNode) -> Result<(), LaunchError> {
        let Some(stdin) = self.stdin.as_mut() else {
            return Ok(());
        };
        crate::control::write_line(stdin, &line).map_err(|e| LaunchError::NodeFailed {
            role: "bridge",
            detail: format!("cannot send `{line}` to the {} bridge: {e}", self.site.name()),
        })
    }

    fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Close its stdin (a stop), then SIGTERM, then SIGKILL, by its pid.
    fn stop(&mut self, grace: Duration) {
        self.stdin.take();
        let start = std::time::Instant::now();
        let mut termed = false;
        while self.alive() {
            if start.elapsed() > grace {
                let _ = self.child.kill();
                break;
            }
            if !termed && start.elapsed() > grace.saturating_sub(STOP_GRACE / 2) {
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

/// A live link: its namespaces (one machine) and its bridges. Fields drop
/// in order: the bridges (killed) before the namespaces (deleted).
pub struct LinkRun {
    bridges: Vec<BridgeProc>,
    /// Every bridge pid this run started (leak checks).
    all_pids: Vec<u32>,
    /// Bridges that failed during the run and were started again.
    restarts: Vec<BridgeRestart>,
    exe: PathBuf,
    /// Both sites here: their namespaces and shaped veth.
    netns: Option<NetnsGuard>,
    spec: LinkSpec,
    dir: PathBuf,
    run_id: String,
}

/// A site's bridge's stderr.
fn bridge_log_path(dir: &Path, site: Site) -> PathBuf {
    dir.join(format!("bridge-{}.log", site.name()))
}

fn link_err(e: impl std::fmt::Display) -> LaunchError {
    LaunchError::Link(e.to_string())
}

/// How long a stopped two-machine bridge may take: the vehicle's waits
/// for the ground's files, the ground's sends them.
fn stop_grace(spec: &LinkSpec) -> Duration {
    match spec {
        LinkSpec::Shaped(_) => STOP_GRACE,
        LinkSpec::Remote(r) => STOP_GRACE + Duration::from_secs_f64(r.wait_s),
    }
}

impl LinkRun {
    /// A link with no bridge started yet.
    fn new(spec: LinkSpec, netns: Option<NetnsGuard>, exe: &Path, dir: &Path, run_id: &str) -> Self {
        LinkRun {
            bridges: Vec::new(),
            all_pids: Vec::new(),
            restarts: Vec::new(),
            exe: exe.to_path_buf(),
            netns,
            spec,
            dir: dir.to_path_buf(),
            run_id: run_id.to_string(),
        }
    }

    /// Set up the link of `spec` (nothing when it has none). Both sites
    /// here: namespaces and shaping, each site's node config next to
    /// `cfg_path` (the run's id suffixed by the site) and both bridges. A
    /// two-machine vehicle: its node config and its bridge, which offers
    /// the run to the ground. Returned once the bridges have found each
    /// other (a two-machine vehicle: once the ground's controller is ready).
    pub fn start(
        spec: &LaunchSpec,
        cfg: &NodeConfig,
        cfg_path: &Path,
        run_id: &str,
    ) -> Result<Option<LinkRun>, LaunchError> {
        let Some(link) = &spec.link else { return Ok(None) };
        if spec.clock == crate::ipc::Clock::Sim {
            return Err(link_err("the link runs in wall clock only (drop --clock sim)"));
        }
        if spec.wait == crate::ipc::WaitMode::Busy {
            return Err(link_err(
                "the link runs with --wait block only (the bridges would busy-poll too)",
            ));
        }
        let netns = match link {
            LinkSpec::Shaped(rate) => {
                netns::preflight().map_err(link_err)?;
                Some(NetnsGuard::create(run_id, *rate).map_err(link_err)?)
            }
            LinkSpec::Remote(r) if r.site == Site::Vehicle => None,
            LinkSpec::Remote(_) => return Err(link_err("a ground site joins a run (LinkRun::join), it starts none")),
        };
        let mut run = LinkRun::new(link.clone(), netns, &spec.exe, &spec.out_dir, run_id);
        let nonce = || super::auth::random::<{ super::auth::NONCE_LEN }>().map(|n| super::auth::to_hex(&n));
        let vehicle_nonce = nonce()?;
        let bridges: Vec<BridgeConfig> = match link {
            LinkSpec::Shaped(_) => {
                // A fresh key per run, readable by its owner only.
                let key_file = spec.out_dir.join(super::RUN_KEY_FILE);
                let _ = std::fs::remove_file(&key_file);
                super::auth::LinkKey::write_new(&key_file).map_err(link_err)?;
                let ground_nonce = nonce()?;
                let endpoint = format!("tcp/{}:{}", netns::VEHICLE_ADDR, netns::ZENOH_PORT);
                Site::ALL
                    .into_iter()
                    .map(|site| BridgeConfig {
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
                        remote: None,
                        key_file: key_file.clone(),
                        loops: spec.loops,
                        vehicle_nonce: Some(vehicle_nonce.clone()),
                        ground_nonce: Some(ground_nonce.clone()),
                    })
                    .collect()
            }
            LinkSpec::Remote(r) => vec![BridgeConfig {
                site: Site::Vehicle,
                run_id: run_id.to_string(),
                local_run_id: Site::Vehicle.local_run_id(run_id),
                listen: r.listen.clone(),
                connect: r.connect.clone(),
                out_dir: spec.out_dir.clone(),
                wait: spec.wait,
                remote: Some(RemoteBridge {
                    wait_s: r.wait_s,
                    offer: Some(Offer {
                        protocol: super::remote::PROTOCOL,
                        run_id: run_id.to_string(),
                        vehicle_nonce: vehicle_nonce.clone(),
                        config: cfg.clone(),
                    }),
                }),
                key_file: r.key_file.clone(),
                loops: spec.loops,
                vehicle_nonce: Some(vehicle_nonce.clone()),
                ground_nonce: None,
            }],
        };
        for b in &bridges {
            let mut c = cfg.clone();
            c.run_id = b.site.local_run_id(run_id);
            rundir::write_json(&super::site_config_path(cfg_path, b.site), &c)?;
        }
        for b in &bridges {
            run.spawn_configured(b)?;
        }
        run.await_ready()?;
        Ok(Some(run))
    }

    /// The ground of a two-machine run: start its bridge, which finds the
    /// vehicle's offer; returned once it holds it, with the offer.
    pub fn join(remote: &RemoteSite, exe: &Path, dir: &Path) -> Result<(LinkRun, Offer), LaunchError> {
        // (The run id is the vehicle's, learnt from its offer below.)
        let mut run = LinkRun::new(LinkSpec::Remote(remote.clone()), None, exe, dir, "");
        let _ = std::fs::remove_file(dir.join(super::OFFER_FILE));
        run.spawn_configured(&BridgeConfig {
            site: Site::Ground,
            // Learnt from the offer.
            run_id: String::new(),
            local_run_id: String::new(),
            listen: remote.listen.clone(),
            connect: remote.connect.clone(),
            out_dir: dir.to_path_buf(),
            wait: crate::ipc::WaitMode::Block,
            remote: Some(RemoteBridge {
                wait_s: remote.wait_s,
                offer: None,
            }),
            key_file: remote.key_file.clone(),
            // Learnt from the offer.
            loops: Default::default(),
            vehicle_nonce: None,
            // Fixed for the run: a restarted ground bridge is the same ground.
            ground_nonce: Some(super::auth::to_hex(
                &super::auth::random::<{ super::auth::NONCE_LEN }>()?
            )),
        })?;
        run.await_ready()?;
        let path = dir.join(super::OFFER_FILE);
        let offer: Offer = std::fs::read_to_string(&path)
            .map_err(|e| link_err(format!("{}: {e}", path.display())))
            .and_then(|t| serde_json::from_str(&t).map_err(|e| link_err(format!("{}: {e}", path.display()))))?;
        run.run_id = offer.run_id.clone();
        run.write_record()?;
        Ok((run, offer))
    }

    /// Write a bridge's config and start it.
    fn spawn_configured(&mut self, b: &BridgeConfig) -> Result<(), LaunchError> {
        let path = self.dir.join(format!("bridge-config-{}.json", b.site.name()));
        rundir::write_json(&path, b)?;
        let bridge = self.spawn(b.site, &path)?;
        self.bridges.push(bridge);
        // Written as soon as a pid exists, so even an interrupted run
        // names what it started.
        self.write_record()
    }

    /// How far ahead of now the graph's t0 is set: a two-machine vehicle's
    /// start must cross the link and be passed on to the ground's
    /// controller before the first sample arrives there.
    pub fn start_lead_ns(&self) -> u64 {
        match &self.spec {
            LinkSpec::Remote(_) => 300_000_000,
            LinkSpec::Shaped(_) => 20_000_000,
        }
    }

    /// The local nodes are ready. A two-machine ground: tell the bridge
    /// (which now asks the vehicle for samples) and wait for the vehicle's
    /// t0, in this machine's clock. Otherwise `None`: the launcher sets t0.
    pub fn peer_start(&mut self) -> Result<Option<u64>, LaunchError> {
        let LinkSpec::Remote(r) = &self.spec else {
            return Ok(None);
        };
        if r.site != Site::Ground {
            return Ok(None);
        }
        let wait_s = r.wait_s;
        let b = &mut self.bridges[0];
        b.send(ToNode::GraphReady)?;
        let until = now_ns() + (wait_s * 1e9) as u64;
        loop {
            if crate::ipc::stop_requested() {
                return Err(LaunchError::Interrupted(self.dir.clone()));
            }
            match b.lines.recv_timeout(Duration::from_millis(50)) {
                Ok(Some(line)) => {
                    if let Ok(FromNode::PeerStarted { t0_ns }) = FromNode::parse(&line) {
                        return Ok(Some(t0_ns));
                    }
                }
                Ok(None) => {
                    return Err(LaunchError::NodeFailed {
                        role: "bridge",
                        detail: format!(
                            "the ground bridge exited before the vehicle started{}",
                            rundir::last_log_line(&self.log_path(Site::Ground))
                        ),
                    })
                }
                Err(_) => {}
            }
            if now_ns() > until {
                return Err(LaunchError::Timeout {
                    secs: wait_s as u64,
                    what: "the vehicle to start".into(),
                });
            }
        }
    }

    /// The graph starts at `t0_ns`: a two-machine vehicle's bridge tells
    /// the ground (the others ignore it).
    pub fn started(&mut self, t0_ns: u64) -> Result<(), LaunchError> {
        for b in &mut self.bridges {
            b.send(ToNode::Start { t0_ns, epoch: 0 })?;
        }
        Ok(())
    }

    fn log_path(&self, site: Site) -> PathBuf {
        bridge_log_path(&self.dir, site)
    }

    fn spawn(&mut self, site: Site, config: &Path) -> Result<BridgeProc, LaunchError> {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.log_path(site))?;
        let exe = &self.exe;
        let mut command = match &self.netns {
            Some(ns) => super::in_netns(ns.names().netns(site), exe),
            None => std::process::Command::new(exe),
        };
        let mut child = command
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
    /// bridges were restarted now and whether a two-machine ground's
    /// vehicle has ended the run.
    pub fn supervise(&mut self, at_s: f64, graph: &crate::scenario::GraphSection) -> Result<LinkPoll, LaunchError> {
        let mut poll = LinkPoll::default();
        let ground_remote = matches!(&self.spec, LinkSpec::Remote(r) if r.site == Site::Ground);
        for i in 0..self.bridges.len() {
            let site = self.bridges[i].site;
            while let Ok(Some(line)) = self.bridges[i].lines.try_recv() {
                match FromNode::parse(&line) {
                    Ok(FromNode::Ready) if !self.bridges[i].ready => {
                        self.bridges[i].ready = true;
                        if let Some(r) = self.restarts.iter_mut().rev().find(|r| r.site == site) {
                            r.restarted_at_s.get_or_insert(at_s);
                        }
                        // A restarted ground bridge asks for samples again.
                        if ground_remote {
                            self.bridges[i].send(ToNode::GraphReady)?;
                        }
                    }
                    Ok(FromNode::PeerEnded) => poll.peer_ended = true,
                    _ => {}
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
            poll.restarted += 1;
        }
        Ok(poll)
    }

    /// `DIR/link.json`: the namespaces and bridge pids of this run (leak checks).
    fn write_record(&self) -> Result<(), LaunchError> {
        let pids: BTreeMap<&str, u32> = self.bridges.iter().map(|b| (b.site.name(), b.child.id())).collect();
        rundir::write_json(
            &self.dir.join("link.json"),
            &json!({ "run_id": self.run_id, "netns": self.netns.as_ref().map(NetnsGuard::names), "bridge_pids": pids, "all_bridge_pids": self.all_pids, "link": self.describe() }),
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
                    // Exit 2: the key (its line says what is wrong with it).
                    if status.code() == Some(2) {
                        return Err(LaunchError::LinkKey(
                            rundir::last_log_line(&self.log_path(site))
                                .trim_start_matches(": ")
                                .trim_start_matches("error: ")
                                .to_string(),
                        ));
                    }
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

    /// `--link`'s value, or which site of a two-machine run this is.
    fn describe(&self) -> String {
        match &self.spec {
            LinkSpec::Shaped(rate) => rate.to_string(),
            LinkSpec::Remote(r) => format!("two machines, this one the {}", r.site.name()),
        }
    }

    /// Stop the bridges (after the graph's nodes are gone), read the link's
    /// counters and the bridges' reports, and remove the namespaces.
    pub fn finish(mut self) -> LinkSummary {
        let mut failures = Vec::new();
        let grace = stop_grace(&self.spec);
        for b in &mut self.bridges {
            // Drain what it printed, so an exit is judged on everything.
            while let Ok(Some(_)) = b.lines.recv_timeout(Duration::from_millis(1)) {}
            if let Ok(Some(status)) = b.child.try_wait() {
                failures.push(format!(
                    "the {} bridge exited ({status}) during the run{}",
                    b.site.name(),
                    rundir::last_log_line(&bridge_log_path(&self.dir, b.site))
                ));
            }
            b.stop(grace);
        }
        // Both bridges' reports: on one machine each wrote its own; across
        // two, the ground sent its own to the vehicle with the controller's.
        let bridges: BTreeMap<String, BridgeReport> = Site::ALL
            .into_iter()
            .filter_map(|s| {
                let path = super::bridge_report_path(&self.dir, s);
                let text = std::fs::read_to_string(path).ok()?;
                let report: BridgeReport = serde_json::from_str(&text).ok()?;
                Some((s.name().to_string(), report))
            })
            .collect();
        let wire = match &self.netns {
            Some(ns) => WireCounts::of_veth(ns),
            None => WireCounts::of_frames(&bridges),
        };
        LinkSummary {
            rate_bps: self.spec.rate().and_then(|r| r.bps()),
            rate: self.describe(),
            bytes: wire.bytes,
            packets: wire.packets,
            drops: wire.drops,
            overlimits: wire.overlimits,
            counted: wire.counted,
            netns: self
                .netns
                .iter()
                .flat_map(|ns| Site::ALL.map(|s| (s.name().to_string(), ns.names().netns(s).to_string())))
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

/// What [`LinkRun::supervise`] saw.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct LinkPoll {
    /// Bridges restarted now.
    pub restarted: u32,
    /// A two-machine ground: the vehicle ended the run.
    pub peer_ended: bool,
}

/// What went over the wire, and how it was counted.
struct WireCounts {
    bytes: LinkDirections,
    packets: LinkDirections,
    drops: u64,
    overlimits: LinkDirections,
    counted: String,
}

impl WireCounts {
    /// The kernel's counters of the shaped veth (one machine).
    fn of_veth(ns: &NetnsGuard) -> Self {
        let ends: BTreeMap<Site, Result<EndCounters, String>> = Site::ALL
            .into_iter()
            .map(|s| (s, ns.counters(s).map_err(|e| e.to_string())))
            .collect();
        let mut counted =
            "from the link's creation to the end of the run (the Zenoh session's handshake and keep-alives included)"
                .to_string();
        for (s, r) in &ends {
            if let Err(e) = r {
                counted.push_str(&format!("; the {} end's counters could not be read: {e}", s.name()));
            }
        }
        let end = |s: Site| ends[&s].as_ref().copied().unwrap_or_default();
        let (v, g) = (end(Site::Vehicle), end(Site::Ground));
        WireCounts {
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
        }
    }

    /// Two machines: no veth of ours to read, so the bridges' own frames
    /// (what each sending bridge put on Zenoh; Zenoh's, TCP/IP's and the
    /// network's overhead not included) and, as drops, the sequence gaps
    /// the receiving bridges saw.
    fn of_frames(bridges: &BTreeMap<String, BridgeReport>) -> Self {
        let sent = |site: &str, streams: &[&str]| -> (u64, u64) {
            let Some(b) = bridges.get(site) else { return (0, 0) };
            streams
                .iter()
                .filter_map(|s| b.streams.get(*s))
                .fold((0, 0), |(bytes, n), s| (bytes + s.frame_bytes, n + s.frames))
        };
        let (g_bytes, g_frames) = sent("vehicle", &["sample"]);
        let (v_bytes, v_frames) = sent("ground", &["command"]);
        let gaps = bridges
            .values()
            .flat_map(|b| b.streams.values())
            .filter_map(|s| s.integrity.map(|i| i.gaps))
            .sum();
        let mut counted = "two machines: the bridges' frames (header, payload, tag, checksum), packets = frames; drops = sequence gaps at the receiving bridges".to_string();
        if !bridges.contains_key("ground") {
            counted.push_str("; the ground bridge's report did not arrive, so to_vehicle is 0");
        }
        WireCounts {
            bytes: LinkDirections {
                to_ground: g_bytes,
                to_vehicle: v_bytes,
            },
            packets: LinkDirections {
                to_ground: g_frames,
                to_vehicle: v_frames,
            },
            drops: gaps,
            overlimits: LinkDirections::default(),
            counted,
        }
    }
}

/// Put a link's figures into a graph run's summary: `link`, the bridges'
/// decode errors under `integrity`, and their `network_*` latency hops.
pub fn attach(summary: &mut GraphSummary, link: LinkSummary) {
    let facts = &mut summary.facts;
    facts.integrity.link_decode_errors = Some(link.decode_errors());
    facts.integrity.link_auth_failures = Some(link.auth_failures());
    facts.integrity.link_replays = Some(link.replays());
    facts.integrity.link_refused_grounds = Some(link.bridges.values().map(|b| b.refused_grounds.len() as u64).sum());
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
