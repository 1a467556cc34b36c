//! Loud skips. A test this machine cannot run (not root, no iproute2,
//! SCHED_FIFO refused) must not pass as if it had tested something:
//! - each test binary that has such tests holds one more test,
//!   [`no_test_is_skipped`], which fails naming every test the machine
//!   cannot run and why, unless `SELFTRIG_ALLOW_SKIPS=1` accepts them;
//! - a skipped test prints `SKIPPED <test>: <why>` past the harness's
//!   capture, so the line shows in a passing run's output too;
//! - with `SELFTRIG_STRICT=1` (`.ci/run` sets it) a skip is a failure,
//!   whatever else is set.

use std::io::Write;

/// Accepts the skips this machine forces (the message names it).
pub const ALLOW_SKIPS: &str = "SELFTRIG_ALLOW_SKIPS";
/// Turns every skip into a failure (CI).
pub const STRICT: &str = "SELFTRIG_STRICT";

fn set(var: &str) -> bool {
    std::env::var(var).is_ok_and(|v| v == "1")
}

/// Print past the test harness's capture (it captures `print!`/`eprint!`
/// only), so the line is seen whether the test passes or not.
fn loud(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// Skip test `name` because of `why`: say so loudly and return (so the
/// caller returns), or fail under [`STRICT`].
pub fn skip(name: &str, why: &str) {
    assert!(
        !set(STRICT),
        "{name} cannot run here ({why}) and {STRICT}=1 allows no skip"
    );
    loud(&format!("SKIPPED {name}: {why}"));
}

/// The test that names every skip of its binary: `skipped` lists the
/// tests (with why) the machine cannot run; empty passes.
pub fn no_test_is_skipped(skipped: &[(&str, String)]) {
    if skipped.is_empty() {
        return;
    }
    let list: Vec<String> = skipped.iter().map(|(t, why)| format!("  {t}: {why}")).collect();
    let text = list.join("\n");
    if set(ALLOW_SKIPS) && !set(STRICT) {
        loud(&format!("SKIPPED ({ALLOW_SKIPS}=1 accepts them):\n{text}"));
        return;
    }
    panic!(
        "{} test(s) of this file cannot run on this machine and pass without testing anything:\n{text}\n\
         run them as root with iproute2 installed, or set {ALLOW_SKIPS}=1 to accept these skips",
        skipped.len()
    );
}

/// Why this process cannot create network namespaces and shape a veth
/// (root, `ip` and `tc` from iproute2), if it cannot.
pub fn cannot_netns() -> Option<String> {
    #[cfg(feature = "link")]
    {
        selftrig_runtime::link::netns::preflight().err().map(|e| e.to_string())
    }
    #[cfg(not(feature = "link"))]
    {
        Some("built without --features link".into())
    }
}

/// Whether `cannot` holds; if it does, skip `name` (see [`skip`]).
pub fn skipped(name: &str, cannot: Option<String>) -> bool {
    match cannot {
        Some(why) => {
            skip(name, &why);
            true
        }
        None => false,
    }
}
