//! The graph across two sites: the vehicle (plant, sampler) and the ground
//! (controller), joined by a link of limited capacity.
//!
//! Within a site every node still talks iceoryx2 zero-copy, unchanged; a
//! **bridge** process per site (`selftrig node bridge`, like iceoryx2's own
//! gateways) forwards the graph's services across Zenoh key expressions
//! `selftrig/<run-id>/<service>`: `sample` vehicle to ground, `command` and
//! `schedule` ground to vehicle, each message as one checked frame
//! ([`wire`]). Each site has its own iceoryx2 service prefix,
//! `selftrig/<run-id>-<site>/`, so the only path between the sites is the
//! bridge, even on one machine where both share /dev/shm.
//!
//! `selftrig run --link RATE` builds both sites on one machine: two network
//! namespaces joined by a veth pair shaped by the kernel's token bucket in
//! each direction ([`netns`]), the vehicle's processes in one, the ground's
//! in the other ([`LinkRun`]). The bridge itself needs the `link` cargo
//! feature (Zenoh); everything else here builds without it.

pub mod netns;
pub mod rate;
mod run;
pub mod wire;

#[cfg(feature = "link")]
mod bridge;

#[cfg(feature = "link")]
pub use bridge::{bridge_main, BridgeError};
pub use rate::{LinkRate, LinkRateError};
pub use run::{attach, take_link_down, LinkRun};

use crate::ipc::{Role, WaitMode};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::Command;

/// One end of the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Site {
    /// Plant and sampler: the vehicle and its sensors.
    Vehicle,
    /// The controller.
    Ground,
}

impl Site {
    /// Both sites, the listening one (vehicle) first.
    pub const ALL: [Site; 2] = [Site::Vehicle, Site::Ground];

    /// Its name in files, ids and summaries.
    pub fn name(self) -> &'static str {
        match self {
            Site::Vehicle => "vehicle",
            Site::Ground => "ground",
        }
    }

    /// Where a graph node runs.
    pub fn of(role: Role) -> Site {
        match role {
            Role::Plant | Role::Sampler => Site::Vehicle,
            Role::Controller => Site::Ground,
        }
    }

    /// The site's own run id for iceoryx2 (`<run-id>-<site>`): its services
    /// live under `selftrig/<run-id>-<site>/`, apart from the other site's.
    pub fn local_run_id(self, run_id: &str) -> String {
        format!("{run_id}-{}", self.name())
    }
}

/// What a bridge process reads at start (`DIR/bridge-<site>.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BridgeConfig {
    /// Which end it serves.
    pub site: Site,
    /// The run id: Zenoh keys are `selftrig/<run_id>/<service>`.
    pub run_id: String,
    /// This site's iceoryx2 run id ([`Site::local_run_id`]).
    pub local_run_id: String,
    /// Zenoh endpoints to listen on (the vehicle's), e.g. `tcp/10.77.0.1:7447`.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (the ground's).
    pub connect: Vec<String>,
    /// The run directory (the bridge writes `bridge-<site>.json` there).
    pub out_dir: PathBuf,
    /// How the site's nodes wait, so the bridge's ports match theirs.
    pub wait: WaitMode,
}

/// The node-config.json of `site`, next to the run's own.
pub fn site_config_path(cfg_path: &Path, site: Site) -> PathBuf {
    cfg_path.with_file_name(format!("node-config-{}.json", site.name()))
}

/// The command that starts graph node `role`: `selftrig node <role>
/// --config FILE`, or, when the run has a link, the same inside its site's
/// network namespace with the site's config (`ip netns exec` execs the node
/// in place, so the child's pid is the node's).
pub fn node_command(link: Option<LinkRate>, exe: &Path, run_id: &str, role: Role, cfg_path: &Path) -> Command {
    match link {
        None => {
            let mut c = Command::new(exe);
            c.args(["node", role.name(), "--config"]).arg(cfg_path);
            c
        }
        Some(_) => {
            let site = Site::of(role);
            let mut c = in_netns(netns::NetnsNames::of(run_id).netns(site), exe);
            c.args(["node", role.name(), "--config"])
                .arg(site_config_path(cfg_path, site));
            c
        }
    }
}

fn in_netns(ns: &str, exe: &Path) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns]).arg(exe);
    c
}

/// 32-bit FNV-1a: a short stable tag of a run id for interface names
/// (no crate needed for eight lines; not a checksum of anything received).
pub(crate) fn fnv1a(bytes: &[u8]) -> u32 {
    let mut h: u32 = 0x811c_9dc5;
    for &b in bytes {
        h ^= u32::from(b);
        h = h.wrapping_mul(0x0100_0193);
    }
    h
}
