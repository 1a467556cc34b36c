//! The launcher: [`run`] starts the three peers, gives the go, collects
//! their reports; `Peer` is its handle on one peer process.

use super::report::{report_of, Hist};
use super::{PingPongError, PingPongOutcome, PingPongSpec, Side};
use crate::ipc::{install_stop_handlers, stop_requested};
use std::path::Path;
use std::process::{Child, Command as Process, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

struct Peer {
    side: Side,
    child: Child,
    lines: Receiver<Option<String>>,
}

impl Peer {
    fn spawn(exe: &Path, peer_args: &[&str], side: Side, spec_json: &str) -> Result<Self, PingPongError> {
        let mut child = Process::new(exe)
            .args(peer_args)
            .arg(side.name())
            .arg("--spec")
            .arg(spec_json)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| PingPongError::Peer {
                side: side.name(),
                detail: format!("cannot start {}: {e}", exe.display()),
            })?;
        let rx = crate::control::line_channel(child.stdout.take().expect("piped"));
        Ok(Self { side, child, lines: rx })
    }

    /// The rest of the first line starting with `prefix`.
    fn expect(&mut self, prefix: &str, budget: Duration) -> Result<String, PingPongError> {
        let start = Instant::now();
        loop {
            if stop_requested() {
                return Err(PingPongError::Peer {
                    side: self.side.name(),
                    detail: "interrupted".into(),
                });
            }
            let left = budget.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(PingPongError::Peer {
                    side: self.side.name(),
                    detail: format!("no {prefix} within {budget:?}"),
                });
            }
            match self.lines.recv_timeout(left.min(Duration::from_millis(100))) {
                Ok(Some(line)) => {
                    if let Some(rest) = line.strip_prefix(prefix) {
                        return Ok(rest.trim().to_string());
                    }
                }
                Ok(None) | Err(RecvTimeoutError::Disconnected) => {
                    let status = self
                        .child
                        .wait()
                        .map(|s| s.to_string())
                        .unwrap_or_else(|e| e.to_string());
                    return Err(PingPongError::Peer {
                        side: self.side.name(),
                        detail: format!("exited ({status}) before {prefix}"),
                    });
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
        }
    }

    fn send_line(&mut self, line: &str) -> Result<(), PingPongError> {
        let stdin = self.child.stdin.as_mut().expect("piped until finish");
        crate::control::write_line(stdin, &line).map_err(|e| PingPongError::Peer {
            side: self.side.name(),
            detail: format!("cannot write to its stdin: {e}"),
        })
    }

    /// Close stdin (the peer stops), wait a little, then kill.
    fn finish(&mut self, grace: Duration) {
        self.child.stdin.take();
        let start = Instant::now();
        while start.elapsed() < grace {
            if !matches!(self.child.try_wait(), Ok(None)) {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Run one ping-pong: start pong, then ping, collect both reports, stop both.
/// `peer_args` are the arguments of `exe` before `<side> --spec JSON`.
pub fn run(spec: &PingPongSpec, exe: &Path, peer_args: &[&str]) -> Result<PingPongOutcome, PingPongError> {
    install_stop_handlers();
    let json = serde_json::to_string(spec).expect("spec serializes");
    // Readers first: the plant peer's command receiver, then pong, then ping.
    let mut plant = Peer::spawn(exe, peer_args, Side::Plant, &json)?;
    let mut pong: Option<Peer> = None;
    let result = (|| {
        plant.expect("READY", Duration::from_secs(20))?;
        let pong = pong.insert(Peer::spawn(exe, peer_args, Side::Pong, &json)?);
        pong.expect("READY", Duration::from_secs(20))?;
        let mut ping = Peer::spawn(exe, peer_args, Side::Ping, &json)?;
        ping.expect("READY", Duration::from_secs(20))?;
        for p in [&mut plant, &mut ping] {
            p.send_line("START")?;
        }
        let run_s = (spec.warmup + spec.round_trips) as f64 * (spec.period_ns as f64 * 1e-9 + 2e-4);
        let ping_result = ping.expect("RESULT ", Duration::from_secs_f64(run_s + 30.0));
        ping.finish(Duration::from_secs(2));
        let ping_report = ping_result.and_then(|r| report_of(Side::Ping, &r))?;
        let collect = |peer: &mut Peer| {
            peer.child.stdin.take();
            report_of(peer.side, &peer.expect("RESULT ", Duration::from_secs(5))?)
        };
        let pong_report = collect(pong)?;
        let plant_report = collect(&mut plant)?;
        Ok(PingPongOutcome {
            forward: pong_report.hist(Hist::Forward)?,
            back: ping_report.hist(Hist::Back)?,
            command: plant_report.hist(Hist::Command)?,
            rtt: ping_report.hist(Hist::Rtt)?,
            ping_lateness: ping_report.hist(Hist::Lateness)?,
            tick_overrun: plant_report.hist(Hist::TickOverrun)?,
            ping_rt: ping_report.rt,
            pong_rt: pong_report.rt,
            plant_rt: plant_report.rt,
            lost: ping_report.lost,
            pids: [ping_report.pid, pong_report.pid, plant_report.pid],
        })
    })();
    if let Some(p) = pong.as_mut() {
        p.finish(Duration::from_secs(2));
    }
    plant.finish(Duration::from_secs(2));
    if result.is_err() {
        // The run already failed; a cleanup failure is only worth a warning.
        crate::launch::warn_cleanup(crate::ipc::cleanup_dead_nodes());
    }
    result
}
