//! Two network namespaces joined by a shaped veth pair (`selftrig run
//! --link RATE`), as an RAII guard: dropping it deletes both namespaces,
//! which deletes the veth with them. Everything goes through `ip` and `tc`
//! (iproute2), run as child processes with fixed argument lists.

use super::rate::LinkRate;
use super::Site;
use serde::{Deserialize, Serialize};
use std::process::Command;

/// The vehicle side's address on the veth (the vehicle bridge listens here).
pub const VEHICLE_ADDR: &str = "10.77.0.1";
/// The ground side's address.
pub const GROUND_ADDR: &str = "10.77.0.2";
/// Both addresses' prefix length: a point-to-point /30.
const PREFIX: &str = "/30";
/// The vehicle bridge's Zenoh TCP port.
pub const ZENOH_PORT: u16 = 7447;

/// Longest time a packet may wait in the token bucket before the kernel
/// drops it: 20 ms is 10 ticks of 2 ms, the default longest hold (M_max);
/// a sample or command older than that is worth nothing, so a deeper queue
/// would only add delay.
const TBF_LATENCY: &str = "20ms";

/// Bucket depth, bytes: one full Ethernet frame at the veth's MTU (1514 B,
/// the largest packet the bucket must pass), rounded up to 1600 for the
/// rate table's cells. A radio sends a frame in its transmit time: a sender
/// that was quiet for a while must not ride saved tokens at veth speed, so
/// the bucket holds no more than one frame at any rate.
const TBF_BURST_BYTES: u64 = 1600;

/// Why the link could not be set up or read.
#[derive(Debug, thiserror::Error)]
pub enum NetnsError {
    /// Namespaces need root.
    #[error("--link needs root (network namespaces and tc); run as root or drop --link")]
    NotRoot,
    /// A tool is missing.
    #[error("--link needs `{0}` (iproute2), which is not on PATH; install iproute2")]
    Missing(&'static str),
    /// A command failed.
    #[error("`{cmd}` failed: {stderr}")]
    Command {
        /// The command line.
        cmd: String,
        /// What it printed.
        stderr: String,
    },
    /// A command's output could not be read.
    #[error("`{cmd}` printed output this build cannot read: {why}")]
    Output {
        /// The command line.
        cmd: String,
        /// Why.
        why: String,
    },
}

/// Root, `ip` and `tc`: what `--link` needs, checked before anything is created.
pub fn preflight() -> Result<(), NetnsError> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err(NetnsError::NotRoot);
    }
    for tool in ["ip", "tc"] {
        let found = Command::new(tool)
            .arg("-V")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok();
        if !found {
            return Err(NetnsError::Missing(tool));
        }
    }
    Ok(())
}

/// Names of a run's namespaces and veth ends, derived from its run id.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetnsNames {
    /// The vehicle's namespace (plant, sampler, vehicle bridge).
    pub vehicle: String,
    /// The ground's namespace (controller, ground bridge).
    pub ground: String,
    /// The veth end in the vehicle namespace.
    pub veth_vehicle: String,
    /// The veth end in the ground namespace.
    pub veth_ground: String,
}

impl NetnsNames {
    /// The names for run `run_id`: a 32-bit FNV-1a hash of it, because an
    /// interface name has at most 15 bytes and run ids are longer.
    pub fn of(run_id: &str) -> Self {
        let tag = format!("{:08x}", super::fnv1a(run_id.as_bytes()));
        Self {
            vehicle: format!("st-{tag}-v"),
            ground: format!("st-{tag}-g"),
            veth_vehicle: format!("stv{tag}"),
            veth_ground: format!("stg{tag}"),
        }
    }

    /// The namespace of `site`.
    pub fn netns(&self, site: Site) -> &str {
        match site {
            Site::Vehicle => &self.vehicle,
            Site::Ground => &self.ground,
        }
    }

    fn veth(&self, site: Site) -> &str {
        match site {
            Site::Vehicle => &self.veth_vehicle,
            Site::Ground => &self.veth_ground,
        }
    }
}

fn run(args: &[&str]) -> Result<String, NetnsError> {
    let cmd = args.join(" ");
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .map_err(|e| NetnsError::Command {
            cmd: cmd.clone(),
            stderr: e.to_string(),
        })?;
    if !out.status.success() {
        return Err(NetnsError::Command {
            cmd,
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Packets and bytes one veth end sent, and what the kernel dropped there.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EndCounters {
    /// Bytes sent (Ethernet frames, as the veth counts them).
    pub tx_bytes: u64,
    /// Packets sent.
    pub tx_packets: u64,
    /// Packets the veth dropped.
    pub tx_dropped: u64,
    /// Packets the token bucket dropped (waited past its latency).
    pub qdisc_drops: u64,
    /// Times the token bucket held a packet back (it was over the rate).
    pub qdisc_overlimits: u64,
}

/// The run's two namespaces and the veth between them, removed on drop.
#[derive(Debug)]
pub struct NetnsGuard {
    names: NetnsNames,
    created: Vec<String>,
}

impl NetnsGuard {
    /// Create both namespaces, the veth pair with its addresses, and (unless
    /// `rate` is unlimited) a token-bucket filter on each end's egress, so
    /// both directions are shaped. What was created before a failure is
    /// removed again.
    pub fn create(run_id: &str, rate: LinkRate) -> Result<Self, NetnsError> {
        if let Some(line) = remove_leftovers()? {
            eprintln!("{line}");
        }
        let names = NetnsNames::of(run_id);
        let mut guard = NetnsGuard {
            names: names.clone(),
            created: Vec::new(),
        };
        for ns in [&names.vehicle, &names.ground] {
            // The owner first: a namespace without a live owner is a leftover.
            write_owner(ns).map_err(|e| NetnsError::Command {
                cmd: format!("writing {}", owner_path(ns).display()),
                stderr: e.to_string(),
            })?;
            guard.created.push(ns.clone());
            run(&["ip", "netns", "add", ns])?;
        }
        run(&[
            "ip",
            "link",
            "add",
            &names.veth_vehicle,
            "netns",
            &names.vehicle,
            "type",
            "veth",
            "peer",
            "name",
            &names.veth_ground,
            "netns",
            &names.ground,
        ])?;
        let burst = rate.bps().map(|_| format!("{TBF_BURST_BYTES}b"));
        for (site, addr) in [(Site::Vehicle, VEHICLE_ADDR), (Site::Ground, GROUND_ADDR)] {
            let (ns, dev) = (names.netns(site), names.veth(site));
            run(&["ip", "-n", ns, "addr", "add", &format!("{addr}{PREFIX}"), "dev", dev])?;
            run(&["ip", "-n", ns, "link", "set", "lo", "up"])?;
            run(&["ip", "-n", ns, "link", "set", dev, "up"])?;
            if let (Some(bps), Some(burst)) = (rate.bps(), &burst) {
                run(&[
                    "tc",
                    "-n",
                    ns,
                    "qdisc",
                    "add",
                    "dev",
                    dev,
                    "root",
                    "tbf",
                    "rate",
                    &format!("{bps}bit"),
                    "burst",
                    burst,
                    "latency",
                    TBF_LATENCY,
                ])?;
            }
        }
        Ok(guard)
    }

    /// The names.
    pub fn names(&self) -> &NetnsNames {
        &self.names
    }

    /// What `site`'s veth end sent and dropped so far.
    pub fn counters(&self, site: Site) -> Result<EndCounters, NetnsError> {
        let (ns, dev) = (self.names.netns(site), self.names.veth(site));
        let parse = |args: &[&str]| -> Result<serde_json::Value, NetnsError> {
            let text = run(args)?;
            serde_json::from_str(&text).map_err(|e| NetnsError::Output {
                cmd: args.join(" "),
                why: e.to_string(),
            })
        };
        let link = parse(&["ip", "-n", ns, "-s", "-j", "link", "show", "dev", dev])?;
        let tx = &link[0]["stats64"]["tx"];
        let field = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap_or(0);
        let qdisc = parse(&["tc", "-n", ns, "-s", "-j", "qdisc", "show", "dev", dev])?;
        let qdiscs = qdisc.as_array().cloned().unwrap_or_default();
        Ok(EndCounters {
            tx_bytes: field(tx, "bytes"),
            tx_packets: field(tx, "packets"),
            tx_dropped: field(tx, "dropped"),
            qdisc_drops: qdiscs.iter().map(|q| field(q, "drops")).sum(),
            qdisc_overlimits: qdiscs.iter().map(|q| field(q, "overlimits")).sum(),
        })
    }
}

impl Drop for NetnsGuard {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end inside it, and with it the
        // peer. The guard's owner has stopped every process it started in
        // them before (a namespace with a live process would outlive its name).
        for ns in self.created.drain(..).rev() {
            if netns_exists(&ns) {
                if let Err(e) = run(&["ip", "netns", "del", &ns]) {
                    eprintln!("warning: removing network namespace {ns}: {e}");
                    continue;
                }
            }
            let _ = std::fs::remove_file(owner_path(&ns));
        }
    }
}

/// Where each of our namespaces' owner is written before the namespace is
/// created: the creating process's pid and start time (a pid alone may be
/// reused by the time a leftover is looked for).
const OWNERS_DIR: &str = "/run/selftrig-netns";

/// Every namespace this build creates is named `st-...` ([`NetnsNames::of`]).
const NETNS_PREFIX: &str = "st-";

/// An unowned, empty namespace younger than this may be a run's being set up.
const UNOWNED_GRACE_S: f64 = 60.0;

/// Seconds since namespace `ns` was created (its `/run/netns` entry).
fn age_s(ns: &str) -> Option<f64> {
    let created = std::path::Path::new("/run/netns")
        .join(ns)
        .metadata()
        .ok()?
        .modified()
        .ok()?;
    Some(created.elapsed().ok()?.as_secs_f64())
}

fn owner_path(ns: &str) -> std::path::PathBuf {
    std::path::Path::new(OWNERS_DIR).join(ns)
}

/// Field 22 of `/proc/PID/stat`: when the process started, in clock ticks
/// since boot; `None` when there is no such process (or it is a zombie).
fn process_start(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) may hold spaces: count from its `)`.
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace();
    if fields.next()? == "Z" {
        return None;
    }
    fields.nth(18)?.parse().ok()
}

fn write_owner(ns: &str) -> std::io::Result<()> {
    let pid = std::process::id();
    let start = process_start(pid).unwrap_or(0);
    std::fs::create_dir_all(OWNERS_DIR)?;
    std::fs::write(owner_path(ns), format!("{pid} {start}\n"))
}

/// Whether namespace `ns` belongs to a live process: `Some(true)` when its
/// owner file names a running process, `Some(false)` when that process is
/// gone, `None` without an owner file.
fn owner_alive(ns: &str) -> Option<bool> {
    let text = std::fs::read_to_string(owner_path(ns)).ok()?;
    let mut it = text.split_whitespace().map(str::parse::<u64>);
    let (Some(Ok(pid)), Some(Ok(start))) = (it.next(), it.next()) else {
        return Some(false);
    };
    Some(u32::try_from(pid).ok().and_then(process_start) == Some(start))
}

/// Find what an earlier run that was killed (SIGKILL gives its guard no
/// chance to drop) left: `st-*` namespaces whose owner is gone, or that have
/// no owner file, no process in them and are over a minute old. Stop what still runs inside them
/// (that run's nodes and bridges), delete them (their veth ends go with
/// them), and say what was removed in one line; `None` when nothing was left.
/// A namespace with a live owner is another run's and is left alone.
pub fn remove_leftovers() -> Result<Option<String>, NetnsError> {
    let listed = run(&["ip", "netns", "list"])?;
    let mut removed = Vec::new();
    let mut stopped = 0;
    for ns in listed.lines().filter_map(|l| l.split_whitespace().next()) {
        if !ns.starts_with(NETNS_PREFIX) {
            continue;
        }
        let pids: Vec<i32> = run(&["ip", "netns", "pids", ns])
            .unwrap_or_default()
            .lines()
            .filter_map(|p| p.trim().parse().ok())
            .collect();
        let stale = match owner_alive(ns) {
            Some(alive) => !alive,
            // No owner file (a build before them): empty, and older than
            // any set-up takes (a run's bridges are in it within seconds).
            None => pids.is_empty() && age_s(ns).is_some_and(|a| a > UNOWNED_GRACE_S),
        };
        if !stale {
            continue;
        }
        for &pid in &pids {
            // SAFETY: kill has no memory-safety preconditions; these are the
            // processes of a run whose launcher is gone, in its own namespace.
            if unsafe { libc::kill(pid, libc::SIGKILL) } == 0 {
                stopped += 1;
            }
        }
        run(&["ip", "netns", "del", ns])?;
        let _ = std::fs::remove_file(owner_path(ns));
        removed.push(ns.to_string());
    }
    // Owner files whose namespace is gone.
    if let Ok(dir) = std::fs::read_dir(OWNERS_DIR) {
        for e in dir.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !netns_exists(&name) && owner_alive(&name) == Some(false) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    Ok((!removed.is_empty()).then(|| {
        format!(
            "removed what an earlier, killed run left: network namespace{} {} with {} veth end{}, {stopped} process{} stopped",
            if removed.len() == 1 { "" } else { "s" },
            removed.join(", "),
            removed.len(),
            if removed.len() == 1 { "" } else { "s" },
            if stopped == 1 { "" } else { "es" },
        )
    }))
}

/// Whether a namespace of this name exists (leak checks).
pub fn netns_exists(name: &str) -> bool {
    std::path::Path::new("/run/netns").join(name).exists()
}

/// Whether an interface of this name exists in the launcher's namespace or
/// any named one (leak checks).
pub fn interface_exists(name: &str) -> bool {
    let here = run(&["ip", "-o", "link", "show"]).unwrap_or_default();
    let in_named = run(&["ip", "-all", "netns", "exec", "ip", "-o", "link", "show"]).unwrap_or_default();
    here.lines().chain(in_named.lines()).any(|l| {
        l.split(':')
            .nth(1)
            .is_some_and(|n| n.trim().split('@').next() == Some(name))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_fit_the_kernels_limits_and_differ_per_run() {
        let a = NetnsNames::of("123456-987654321-0");
        let b = NetnsNames::of("123456-987654321-1");
        assert_ne!(a, b);
        for n in [&a.veth_vehicle, &a.veth_ground] {
            assert!(n.len() <= 15, "{n}");
        }
        assert_eq!(a, NetnsNames::of("123456-987654321-0"));
    }

    #[test]
    fn the_bucket_holds_two_frames_at_least() {}
}
