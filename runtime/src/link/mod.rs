//! The graph across two sites: the vehicle (plant, sampler) and the ground
//! (controller), joined by a link of limited capacity.
//!
//! Within a site every node still talks iceoryx2 zero-copy, unchanged; a
//! **bridge** process per site (`selftrig node bridge`, like iceoryx2's own
//! gateways) forwards the graph's services across Zenoh key expressions
//! `selftrig/<run-id>/<service>`: `sample` vehicle to ground, `command`
//! ground to vehicle, each message as one checked frame ([`wire`]); a graph
//! of several loops (`--loops N`), `selftrig/<run-id>/loop<i>/<service>`,
//! one bridge per site carrying every loop. Each site has its own iceoryx2 service prefix,
//! `selftrig/<run-id>-<site>/`, so the only path between the sites is the
//! bridge, even on one machine where both share /dev/shm.
//!
//! Two ways to run it ([`LinkSpec`]):
//! - `selftrig run --link RATE` builds both sites on one machine: two network
//!   namespaces joined by a veth pair shaped by the kernel's token bucket in
//!   each direction ([`netns`]), the vehicle's processes in one, the
//!   ground's in the other ([`LinkRun`]);
//! - `selftrig run --site vehicle --zenoh-listen tcp/0.0.0.0:7447` on one
//!   machine and `selftrig run --site ground --zenoh-connect tcp/HOST:7447`
//!   on another: each runs its own site's nodes and bridge. The vehicle's
//!   bridge offers the run (its id, scenario and policy) to the ground's,
//!   which sets up the controller from it; the ground's bridge measures the
//!   offset between the two machines' clocks and keeps every timestamp that
//!   crosses in the receiving site's clock ([`remote`]); at the end it sends
//!   the controller's report to the vehicle, whose summary.json merges it.
//!
//! The bridge itself needs the `link` cargo feature (Zenoh); everything else
//! here builds without it.

pub mod auth;
pub mod netns;
pub mod rate;
pub mod remote;
mod run;
pub mod wire;

#[cfg(feature = "link")]
mod bridge;
#[cfg(feature = "link")]
mod handshake;

#[cfg(feature = "link")]
pub use bridge::{bridge_main, BridgeError};
pub use rate::{LinkRate, LinkRateError};
pub use run::{attach, take_link_down, LinkPoll, LinkRun};

use crate::ipc::{NodeConfig, Role, WaitMode};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::Command;

/// One end of the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Site {
    /// Plant and sampler: the vehicle and its sensors.
    #[cfg_attr(feature = "clap", value(help = "Plant and sampler; offers the run to the ground"))]
    Vehicle,
    /// The controller.
    #[cfg_attr(
        feature = "clap",
        value(help = "The controller; joins the vehicle's run (scenario and policy are the vehicle's)")
    )]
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

    /// The graph nodes of the site.
    pub fn roles(self) -> &'static [Role] {
        match self {
            Site::Vehicle => &[Role::Plant, Role::Sampler],
            Site::Ground => &[Role::Controller],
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

/// How a graph run spans two sites.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkSpec {
    /// Both sites on this machine, in two network namespaces joined by a
    /// veth shaped to this rate (`--link RATE`).
    Shaped(LinkRate),
    /// This machine is one site; the other site's `selftrig run --site`
    /// runs elsewhere (`--site`).
    Remote(RemoteSite),
}

impl LinkSpec {
    /// The shaped rate, when both sites are here.
    pub fn rate(&self) -> Option<LinkRate> {
        match self {
            LinkSpec::Shaped(r) => Some(*r),
            LinkSpec::Remote(_) => None,
        }
    }

    /// The nodes this machine runs.
    pub fn local_roles(&self) -> &'static [Role] {
        match self {
            LinkSpec::Shaped(_) => &Role::ALL,
            LinkSpec::Remote(r) => r.site.roles(),
        }
    }
}

/// This machine's end of a two-machine run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteSite {
    /// Which end.
    pub site: Site,
    /// Zenoh endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to, e.g. `tcp/10.0.0.2:7447`.
    pub connect: Vec<String>,
    /// How long to wait for the other site (its user may start it later), s.
    pub wait_s: f64,
    /// The link key (`--link-key FILE`, the same file on both machines).
    pub key_file: PathBuf,
}

/// What the vehicle's bridge offers the ground's (the Zenoh queryable
/// [`remote::OFFER_KEY`]): the run to join.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Offer {
    /// [`remote::PROTOCOL`] of the offering side; another is refused.
    pub protocol: u32,
    /// The run id (Zenoh keys `selftrig/<run_id>/...`).
    pub run_id: String,
    /// The vehicle's pairing nonce, hex: part of the session key, so a
    /// pairing of an earlier run with the same link key does not verify.
    pub vehicle_nonce: String,
    /// The vehicle's node config: the ground takes scenario, policy, wait
    /// mode and loops from it, and sets its own run id, directory and
    /// real-time placement.
    pub config: NodeConfig,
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
    /// A two-machine run: the handshake with the other site (`None`: both
    /// sites on this machine, started together by one launcher).
    #[serde(default)]
    pub remote: Option<RemoteBridge>,
    /// The link key's file ([`auth::LinkKey::load`]).
    pub key_file: PathBuf,
    /// The graph's loops: the bridge forwards each loop's streams (a
    /// two-machine ground learns them from the offer).
    #[serde(default)]
    pub loops: crate::loops::LoopSpec,
    /// The vehicle's pairing nonce, hex (a two-machine ground learns it
    /// from the offer).
    #[serde(default)]
    pub vehicle_nonce: Option<String>,
    /// The ground's pairing nonce, hex: fixed for the run, so a restarted
    /// ground bridge is the same ground (a vehicle learns it when it pairs,
    /// unless both sites are here).
    #[serde(default)]
    pub ground_nonce: Option<String>,
}

/// A two-machine bridge's part of the handshake.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RemoteBridge {
    /// How long to wait for the other site, s.
    pub wait_s: f64,
    /// The vehicle's offer; the ground's bridge has none (its `run_id` is
    /// learnt from the offer it receives).
    pub offer: Option<Offer>,
}

/// Where a two-machine ground's bridge writes the offer it joined.
pub const OFFER_FILE: &str = "offer.json";

/// Where a vehicle's bridge writes the ground it paired with, so that a
/// restarted vehicle bridge accepts that ground only.
pub const PAIRING_FILE: &str = "pairing-vehicle.json";

/// Where `--link` writes the run's fresh key (mode 0600).
pub const RUN_KEY_FILE: &str = "link.key";

/// Where a site's bridge writes its report (`summary::BridgeReport`).
pub fn bridge_report_path(dir: &Path, site: Site) -> PathBuf {
    dir.join(format!("bridge-{}.json", site.name()))
}

/// The node-config.json of `site`, next to the run's own.
pub fn site_config_path(cfg_path: &Path, site: Site) -> PathBuf {
    cfg_path.with_file_name(format!("node-config-{}.json", site.name()))
}

/// The command that starts graph node `role`: `selftrig node <role>
/// --config FILE`; with a link, with its site's config, and on one machine
/// inside its site's network namespace (`ip netns exec` execs the node in
/// place, so the child's pid is the node's).
pub fn node_command(link: Option<&LinkSpec>, exe: &Path, run_id: &str, role: Role, cfg_path: &Path) -> Command {
    let site = Site::of(role);
    let (mut c, cfg) = match link {
        None => (Command::new(exe), cfg_path.to_path_buf()),
        Some(LinkSpec::Shaped(_)) => (
            in_netns(netns::NetnsNames::of(run_id).netns(site), exe),
            site_config_path(cfg_path, site),
        ),
        Some(LinkSpec::Remote(_)) => (Command::new(exe), site_config_path(cfg_path, site)),
    };
    c.args(["node", role.name(), "--config"]).arg(cfg);
    c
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
