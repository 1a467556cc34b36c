//! Child processes the tests start: each in its own process group, with a
//! time limit, stdout and stderr read concurrently (a child blocked on a
//! full pipe can never deadlock the test), and the whole group killed when
//! the handle drops, also when the test panics. A launcher's nodes and
//! bridges are in its group, so nothing it started outlives a failed test.

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::process::{Command, ExitStatus, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long a `selftrig` command may take unless the test says otherwise:
/// the longest command of the suite (a 20 s run in real time, with its
/// probe, set-up and teardown, on a loaded machine) takes well under a
/// minute; ten times more is a hang, not load.
pub const DEFAULT_LIMIT: Duration = Duration::from_secs(600);

/// Output read so far from one pipe.
type Sink = Arc<Mutex<Vec<u8>>>;

fn drain(mut pipe: impl Read + Send + 'static, sink: Sink) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let mut buf = [0u8; 8192];
        while let Ok(n) = pipe.read(&mut buf) {
            if n == 0 {
                break;
            }
            sink.lock()
                .unwrap_or_else(|e| e.into_inner())
                .extend_from_slice(&buf[..n]);
        }
    })
}

/// A running child and its process group; killed (the group) on drop.
pub struct Child {
    child: std::process::Child,
    what: String,
    stdout: Sink,
    stderr: Sink,
    readers: Vec<JoinHandle<()>>,
    status: Option<ExitStatus>,
    cleanups: Vec<Box<dyn FnOnce()>>,
}

impl Child {
    /// Start `cmd` in a new process group with stdout and stderr captured
    /// (stdin closed); `what` names it in failure messages.
    pub fn spawn(mut cmd: Command, what: &str) -> Child {
        cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        cmd.process_group(0);
        let mut child = cmd.spawn().unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
        let (stdout, stderr) = (Sink::default(), Sink::default());
        let readers = vec![
            drain(child.stdout.take().expect("piped"), stdout.clone()),
            drain(child.stderr.take().expect("piped"), stderr.clone()),
        ];
        Child {
            child,
            what: what.to_string(),
            stdout,
            stderr,
            readers,
            status: None,
            cleanups: Vec::new(),
        }
    }

    /// Also run `f` when this handle drops, after the group was killed
    /// (e.g. remove network namespaces a killed launcher could not).
    pub fn on_drop(mut self, f: impl FnOnce() + 'static) -> Self {
        self.cleanups.push(Box::new(f));
        self
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Send `sig` to the child alone (not its group): what a user's ^C or
    /// `kill` does to the launcher.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill has no memory-safety preconditions; the pid is our
        // child's, not yet reaped (so not reused).
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// What it printed so far on stderr.
    pub fn stderr_so_far(&self) -> String {
        String::from_utf8_lossy(&self.stderr.lock().unwrap_or_else(|e| e.into_inner())).into_owned()
    }

    /// Its exit status if it has exited (reaped here).
    pub fn try_status(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().expect("try_wait");
        }
        self.status
    }

    /// Fail the test if it has exited already (what it printed is shown).
    pub fn assert_running(&mut self) {
        if let Some(status) = self.try_status() {
            panic!("{} exited early ({status}): {}", self.what, self.stderr_so_far());
        }
    }

    /// Wait for it to exit and for both pipes to close, at most `limit`;
    /// past that the group is killed and the test fails with what it printed.
    pub fn wait(mut self, limit: Duration) -> Output {
        let until = Instant::now() + limit;
        while self.try_status().is_none() {
            if Instant::now() > until {
                self.kill_group();
                panic!(
                    "{} did not exit within {limit:?} (killed)\nstdout: {}\nstderr: {}",
                    self.what,
                    String::from_utf8_lossy(&self.stdout.lock().unwrap()),
                    self.stderr_so_far()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // Its children may still hold the pipes: bounded too.
        while self.readers.iter().any(|r| !r.is_finished()) {
            if Instant::now() > until {
                self.kill_group();
                panic!("{} exited but something it started still holds its output", self.what);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        for r in self.readers.drain(..) {
            let _ = r.join();
        }
        let take = |s: &Sink| std::mem::take(&mut *s.lock().unwrap_or_else(|e| e.into_inner()));
        Output {
            status: self.status.expect("exited"),
            stdout: take(&self.stdout),
            stderr: take(&self.stderr),
        }
    }

    fn kill_group(&mut self) {
        // SAFETY: as in `signal`; a negative pid names the process group the
        // child leads (its pid), which holds everything it started.
        unsafe { libc::kill(-(self.child.id() as i32), libc::SIGKILL) };
        let _ = self.child.wait();
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        // Even after the launcher exited, a node it lost track of may live on
        // in its group: the group goes, whatever happened.
        // SAFETY: as in `kill_group`; while we hold the (maybe zombie) child
        // unreaped or just reaped, the group id is not reused by another
        // session's leader.
        unsafe { libc::kill(-(self.child.id() as i32), libc::SIGKILL) };
        if self.status.is_none() {
            let _ = self.child.wait();
        }
        for f in self.cleanups.drain(..) {
            f();
        }
    }
}

/// Run `cmd` to completion within `limit` (see [`Child`]).
pub fn run_within(cmd: Command, what: &str, limit: Duration) -> Output {
    Child::spawn(cmd, what).wait(limit)
}

/// Wait until `cond` holds, polling every 20 ms, at most `limit`; fails the
/// test naming `what` it waited for. A condition, never a fixed sleep.
pub fn wait_until(what: &str, limit: Duration, mut cond: impl FnMut() -> bool) {
    let until = Instant::now() + limit;
    while !cond() {
        assert!(Instant::now() < until, "waited {limit:?} for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A TCP port on 127.0.0.1 that nothing listens on, for a child to listen
/// on. Releasing a `bind(0)` port before the child binds it is a race: the
/// kernel hands ports of its ephemeral range to any socket that connects
/// (other tests' Zenoh sessions do, all the time). So the port comes from
/// below that range (`net.ipv4.ip_local_port_range`), where the kernel
/// never picks one by itself, at an offset of this process's pid (two test
/// binaries at once start apart), is checked to be free, and is never
/// handed out twice by this process.
pub fn free_port() -> u16 {
    static NEXT: Mutex<Option<u16>> = Mutex::new(None);
    let low = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|r| r.split_whitespace().next()?.parse::<u16>().ok())
        .unwrap_or(32768);
    let base = 10_000u16.min(low / 2);
    let span = low - base;
    let mut next = NEXT.lock().unwrap_or_else(|e| e.into_inner());
    let mut port = next.unwrap_or(base + (std::process::id() % u32::from(span)) as u16);
    for _ in 0..span {
        let candidate = port;
        port = if port + 1 >= low { base } else { port + 1 };
        if std::net::TcpListener::bind(("127.0.0.1", candidate)).is_ok() {
            *next = Some(port);
            return candidate;
        }
    }
    panic!("no free TCP port in {base}..{low}");
}
