//! The comparison table: one column per run, one row per measure, then the
//! savings of every triggered run against its two fair baselines (periodic
//! 2 ms, and periodic at the same average rate) and a verdict that says
//! plainly when a baseline dominates it.

use super::data::{FloorRatios, Run, MACHINE_GOAL};
use selftrig_runtime::ipc::Role;
use selftrig_runtime::scenario::ActuationKind;
use selftrig_runtime::summary::{WindowStats, WINDOWS};
use serde_json::{json, Value};
use std::fmt::Write as _;

/// The latency histograms summary.json may carry, in display order.
pub const LATENCIES: [(&str, &str); 8] = [
    ("e2e", "e2e: sensor read -> command at plant"),
    ("sampler_to_controller", "hop sampler -> controller"),
    ("controller_to_plant", "hop controller -> plant"),
    ("controller_to_sampler", "hop controller -> sampler"),
    ("controller_compute", "controller compute"),
    ("scheduler_decision", "scheduler decision"),
    ("sampler_wakeup_lateness", "sampler wake-up lateness"),
    ("plant_step_overrun", "plant tick end past deadline"),
];

/// Which fair baseline a comparison is against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BaselineKind {
    /// Periodic sampling every tick (2 ms).
    EveryTick,
    /// Periodic sampling at the run's average rate, rounded to whole ticks.
    EqualRate,
}

impl BaselineKind {
    pub fn title(self) -> &'static str {
        match self {
            BaselineKind::EveryTick => "periodic every tick (2 ms)",
            BaselineKind::EqualRate => "periodic at the same average rate",
        }
    }

    pub fn key(self) -> &'static str {
        match self {
            BaselineKind::EveryTick => "periodic_every_tick",
            BaselineKind::EqualRate => "periodic_equal_rate",
        }
    }
}

/// How a triggered run stands against one baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The baseline uses no more samples and tracks better on both errors.
    Dominated,
    /// The run uses no more samples and tracks at least as well.
    Dominates,
    /// Fewer samples, larger error (or the other way round).
    TradeOff,
    /// The two errors move in opposite directions.
    Mixed,
}

impl Verdict {
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Dominated => "DOMINATED",
            Verdict::Dominates => "dominates",
            Verdict::TradeOff => "trade-off",
            Verdict::Mixed => "mixed",
        }
    }
}

/// One triggered run against one baseline.
#[derive(Debug, Clone)]
pub struct Comparison {
    pub run: usize,
    pub kind: BaselineKind,
    /// Interval of the wanted periodic baseline, in ticks.
    pub want_ticks: u64,
    /// Index of the baseline run, when one was found.
    pub baseline: Option<usize>,
}

fn scored(run: &Run) -> Option<f64> {
    Some(run.core().scored().0 as f64)
}

fn same_setting(a: &Run, b: &Run) -> bool {
    let close = |x: Option<f64>, y: Option<f64>| match (x, y) {
        (Some(x), Some(y)) => (x - y).abs() <= 1e-9 * x.abs().max(1.0),
        _ => false,
    };
    let (a, b) = (a.core(), b.core());
    a.scenario == b.scenario && a.actuation == b.actuation && close(Some(a.duration_s), Some(b.duration_s))
}

/// Find both baselines of every triggered run among `runs`, preferring a
/// baseline from the same parent directory (the same `selftrig run`).
pub fn comparisons(runs: &[Run]) -> Vec<Comparison> {
    let mut out = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        if r.is_periodic() {
            continue;
        }
        let find = |ticks: u64| {
            let candidates: Vec<usize> = runs
                .iter()
                .enumerate()
                .filter(|(_, b)| b.is_periodic() && b.interval_ticks() == Some(ticks) && same_setting(r, b))
                .map(|(j, _)| j)
                .collect();
            candidates
                .iter()
                .copied()
                .find(|&j| runs[j].dir.parent() == r.dir.parent())
                .or(candidates.first().copied())
        };
        out.push(Comparison {
            run: i,
            kind: BaselineKind::EveryTick,
            want_ticks: 1,
            baseline: find(1),
        });
        let n = r.core().equal_rate_ticks();
        out.push(Comparison {
            run: i,
            kind: BaselineKind::EqualRate,
            want_ticks: n,
            baseline: find(n),
        });
    }
    out
}

/// A tracking statistic over the window after the settle time (steady and
/// perturbed windows together, weighted by ticks): the verdict's error.
pub fn after_settle_rms(run: &Run, rms: Rms) -> Option<f64> {
    let c = run.core();
    let (s, p) = (rms(&c.steady), rms(&c.perturbed));
    let (ns, np) = (c.steady.ticks as f64, c.perturbed.ticks as f64);
    if ns + np <= 0.0 {
        return Some(rms(&c.all));
    }
    Some(((s * s * ns + p * p * np) / (ns + np)).sqrt())
}

/// Which RMS of a window.
pub type Rms = fn(&WindowStats) -> f64;

/// Position RMS, m.
pub const POS_RMS: Rms = |w| w.pos_rms_m;

/// Attitude RMS, rad.
pub const ATT_RMS: Rms = |w| w.att_rms_rad;

fn cpu_pair(run: &Run) -> Option<f64> {
    run.graph().map(|g| g.cpu_s.sampler + g.cpu_s.controller)
}

fn messages_total(run: &Run) -> Option<f64> {
    run.graph().map(|g| g.messages.total as f64)
}

fn bytes_total(run: &Run) -> Option<f64> {
    run.graph().map(|g| g.bytes.total as f64)
}

/// Percent saved: positive when `x` is below `base`.
fn saved(x: f64, base: f64) -> Option<f64> {
    (base > 0.0).then(|| 100.0 * (base - x) / base)
}

/// Percent change: positive when `x` is above `base`.
fn change(x: f64, base: f64) -> Option<f64> {
    (base > 0.0).then(|| 100.0 * (x - base) / base)
}

/// The verdict of `run` against `base`: samples and errors both over the
/// window after the settle time.
pub fn verdict(run: &Run, base: &Run) -> Option<Verdict> {
    let (ns, nb) = (scored(run)?, scored(base)?);
    let (ps, pb) = (after_settle_rms(run, POS_RMS)?, after_settle_rms(base, POS_RMS)?);
    let (as_, ab) = (after_settle_rms(run, ATT_RMS)?, after_settle_rms(base, ATT_RMS)?);
    let worse = ps > pb && as_ > ab;
    let better = ps <= pb && as_ <= ab;
    Some(if ns >= nb && worse {
        Verdict::Dominated
    } else if ns <= nb && better {
        Verdict::Dominates
    } else if worse || better {
        Verdict::TradeOff
    } else {
        Verdict::Mixed
    })
}

enum Row {
    Section(String),
    Data(String, Vec<String>),
}

/// The rendered table and its machine-readable twin.
pub struct Rendered {
    pub text: String,
    pub json: Value,
}

fn dash() -> String {
    "-".into()
}

fn f1(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.1}")).unwrap_or_else(dash)
}

fn f2(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.2}")).unwrap_or_else(dash)
}

fn int(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.0}")).unwrap_or_else(dash)
}

fn signed(x: Option<f64>) -> String {
    x.map(|v| format!("{v:+.1}")).unwrap_or_else(dash)
}

fn bytes(x: Option<f64>) -> String {
    match x {
        Some(b) if b >= 1e6 => format!("{:.2} MB", b / 1e6),
        Some(b) if b >= 1e3 => format!("{:.1} kB", b / 1e3),
        Some(b) => format!("{b:.0} B"),
        None => dash(),
    }
}

/// Column headers: the labels, made unique with their parent directory.
fn headers(runs: &[Run]) -> Vec<String> {
    let labels: Vec<String> = runs.iter().map(|r| r.label().to_string()).collect();
    labels
        .iter()
        .zip(runs)
        .map(|(l, r)| {
            if labels.iter().filter(|x| *x == l).count() > 1 {
                let (parent, name) = r.dir_names();
                if name == *l {
                    format!("{parent}/{l}")
                } else {
                    format!("{name}/{l}")
                }
            } else {
                l.clone()
            }
        })
        .collect()
}

fn window_label(run: Option<&Run>, name: &str) -> String {
    let s = run.and_then(|r| r.settle_s());
    let o = run.and_then(|r| r.onset_s());
    let d = run.map(|r| r.core().duration_s);
    match (name, s, o, d) {
        ("all", _, _, Some(d)) => format!("all [0, {d:.0} s]"),
        ("steady", Some(s), Some(o), _) => format!("steady [{s:.1}, {o:.1}) s"),
        ("perturbed", _, Some(o), Some(d)) => format!("perturbed [{o:.1}, {d:.0}] s"),
        _ => name.to_string(),
    }
}

/// The machine floor (summary.json `machine`) and the graph's wake-up
/// lateness and tick overrun over it, with whether the 1.5x goal holds.
fn machine_rows(runs: &[Run], rows: &mut Vec<Row>) {
    rows.push(Row::Section(format!(
        "machine floor (wake-up of a bare thread placed as the plant, probed before the run); goal <= {MACHINE_GOAL}x"
    )));
    let with = |f: &dyn Fn(&FloorRatios) -> String| -> Vec<String> {
        runs.iter()
            .map(|r| r.floor_ratios().map(|m| f(&m)).unwrap_or_else(dash))
            .collect()
    };
    let ratio_pair = |r: &[Option<f64>; 2]| format!("{}/{}", f2(r[0]), f2(r[1]));
    rows.push(Row::Data(
        "  machine floor us p50/p99".into(),
        with(&|m| format!("{}/{}", f1(Some(m.floor_p50_ns / 1e3)), f1(Some(m.floor_p99_ns / 1e3)))),
    ));
    rows.push(Row::Data(
        "  sampler wake-up lateness / floor".into(),
        with(&|m| ratio_pair(&m.sampler)),
    ));
    rows.push(Row::Data(
        "  plant tick overrun / floor".into(),
        with(&|m| ratio_pair(&m.plant)),
    ));
    rows.push(Row::Data(
        format!("  within {MACHINE_GOAL}x of the floor"),
        with(&|m| if m.holds() { "yes".into() } else { "NO".into() }),
    ));
}

pub fn render(runs: &[Run]) -> Rendered {
    let comps = comparisons(runs);
    let heads = headers(runs);
    let mut rows = Vec::new();
    let mut data =
        |name: &str, f: &dyn Fn(&Run) -> String| rows.push(Row::Data(name.to_string(), runs.iter().map(f).collect()));
    data("policy", &|r| r.policy_text());
    data("clock", &|r| r.clock().to_string());
    data("scenario / actuation", &|r| {
        let actuation = match r.core().actuation {
            ActuationKind::Hold => "hold",
            ActuationKind::Horizon => "horizon",
        };
        format!("{}/{actuation}", r.core().scenario)
    });
    data("samples", &|r| r.core().samples.to_string());
    data("samples after settle *", &|r| int(scored(r)));
    data("mean interval ms (m_k min..max)", &|r| {
        format!(
            "{} ({}..{})",
            f2(Some(r.core().mean_interval_ms)),
            r.core().min_interval_ticks,
            r.core().max_interval_ticks
        )
    });
    data("messages sample/command/schedule", &|r| match r.graph() {
        Some(g) => format!("{}/{}/{}", g.messages.sample, g.messages.command, g.messages.schedule),
        None => dash(),
    });
    data("messages total", &|r| int(messages_total(r)));
    data("bytes total", &|r| bytes(bytes_total(r)));
    data("controller activations", &|r| {
        int(r.graph().map(|g| g.activations as f64))
    });
    let cpu_ms = |r: &Run, node: Role| f1(r.graph().map(|g| g.cpu_s.get(node) * 1e3));
    data("CPU ms plant", &|r| cpu_ms(r, Role::Plant));
    data("CPU ms sampler", &|r| cpu_ms(r, Role::Sampler));
    data("CPU ms controller", &|r| cpu_ms(r, Role::Controller));
    data("CPU ms sampler+controller", &|r| f1(cpu_pair(r).map(|v| v * 1e3)));
    data(
        "CPU ms recorder (% of smp+ctl)",
        &|r| match r.graph().and_then(|g| g.recording.as_ref()) {
            Some(rec) => format!("{:.1} ({:.1} %)", rec.cpu_s * 1e3, rec.percent_of_sampler_controller),
            None => dash(),
        },
    );
    data("ctx switches smp+ctl vol/invol", &|r| match r
        .graph()
        .map(|g| (g.context_switches.sampler, g.context_switches.controller))
    {
        Some((s, c)) => format!("{}/{}", s.voluntary + c.voluntary, s.involuntary + c.involuntary),
        None => dash(),
    });
    data(
        "deadline misses plant/smp/ctl",
        &|r| match r.graph().map(|g| g.deadline_misses) {
            Some(m) => format!("{}/{}/{}", m.plant, m.sampler, m.controller),
            None => dash(),
        },
    );
    rows.push(Row::Section("latency us, p50/p99".into()));
    let mut names: Vec<(String, String)> = LATENCIES.iter().map(|(k, d)| (k.to_string(), d.to_string())).collect();
    for r in runs {
        if let Some(g) = r.graph() {
            for k in g.latency_ns.keys() {
                if !names.iter().any(|(n, _)| n == k) {
                    names.push((k.clone(), k.clone()));
                }
            }
        }
    }
    let mut any_latency = false;
    for (key, desc) in &names {
        if !runs.iter().any(|r| r.latency(key).is_some()) {
            continue;
        }
        any_latency = true;
        let us = |ns: u64| f1(Some(ns as f64 / 1e3));
        let cell = |r: &Run| match r.latency(key) {
            Some(p) => format!("{}/{}", us(p.p50), us(p.p99)),
            None => dash(),
        };
        rows.push(Row::Data(format!("  {desc}"), runs.iter().map(cell).collect()));
        if key == "e2e" {
            let tail = |r: &Run| match r.latency(key) {
                Some(p) => format!("{}/{}", us(p.p999), us(p.max)),
                None => dash(),
            };
            rows.push(Row::Data("  e2e p99.9/max".into(), runs.iter().map(tail).collect()));
        }
    }
    if !any_latency {
        rows.push(Row::Data(
            "  none recorded".into(),
            runs.iter().map(|_| dash()).collect(),
        ));
    }
    if runs.iter().any(|r| r.floor_ratios().is_some()) {
        machine_rows(runs, &mut rows);
    }
    let first = runs.first();
    rows.push(Row::Section("tracking error per window: rms/max".into()));
    for (i, w) in WINDOWS.into_iter().enumerate() {
        let pos: fn(&WindowStats) -> (f64, f64) = |s| (s.pos_rms_m, s.pos_max_m);
        let att: fn(&WindowStats) -> (f64, f64) = |s| (s.att_rms_rad, s.att_max_rad);
        for (what, stat, unit) in [("pos", pos, "mm"), ("att", att, "mrad")] {
            let cell = |r: &Run| {
                let (a, b) = stat(r.core().windows()[i]);
                format!("{:.2}/{:.2}", a * 1e3, b * 1e3)
            };
            rows.push(Row::Data(
                format!("  {} {what} {unit}", window_label(first, w)),
                runs.iter().map(cell).collect(),
            ));
        }
    }
    rows.push(Row::Data(
        "  after settle: pos mm, att mrad rms *".into(),
        runs.iter()
            .map(|r| match (after_settle_rms(r, POS_RMS), after_settle_rms(r, ATT_RMS)) {
                (Some(p), Some(a)) => format!("{:.2}, {:.2}", p * 1e3, a * 1e3),
                _ => dash(),
            })
            .collect(),
    ));
    rows.push(Row::Data(
        "bounded".into(),
        runs.iter().map(|r| r.core().bounded.to_string()).collect(),
    ));

    let mut notes: Vec<String> = Vec::new();
    let mut json_comps = Vec::new();
    for kind in [BaselineKind::EveryTick, BaselineKind::EqualRate] {
        let of_kind: Vec<&Comparison> = comps.iter().filter(|c| c.kind == kind).collect();
        if of_kind.is_empty() {
            continue;
        }
        rows.push(Row::Section(format!(
            "savings vs {} (% saved; error: % change, + = worse)",
            kind.title()
        )));
        let cell_for = |f: &dyn Fn(&Comparison, &Run, &Run) -> String| -> Vec<String> {
            (0..runs.len())
                .map(|i| match of_kind.iter().find(|c| c.run == i) {
                    Some(c) => match c.baseline {
                        Some(b) => f(c, &runs[i], &runs[b]),
                        None => format!("missing periodic-{}", c.want_ticks),
                    },
                    None => String::new(),
                })
                .collect()
        };
        rows.push(Row::Data(
            "  baseline".into(),
            cell_for(&|c, _, b| format!("{} ({} tick)", b.label(), c.want_ticks)),
        ));
        let pct = |f: fn(&Run) -> Option<f64>| {
            move |_: &Comparison, r: &Run, b: &Run| match (f(r), f(b)) {
                (Some(x), Some(y)) => f1(saved(x, y)),
                _ => dash(),
            }
        };
        rows.push(Row::Data("  samples after settle saved".into(), cell_for(&pct(scored))));
        rows.push(Row::Data("  messages saved".into(), cell_for(&pct(messages_total))));
        rows.push(Row::Data("  bytes saved".into(), cell_for(&pct(bytes_total))));
        rows.push(Row::Data(
            "  CPU sampler+controller saved".into(),
            cell_for(&|_, r, b| {
                if r.clock() != b.clock() && cpu_pair(r).is_some() && cpu_pair(b).is_some() {
                    format!("n/a ({} vs {})", r.clock(), b.clock())
                } else {
                    match (cpu_pair(r), cpu_pair(b)) {
                        (Some(x), Some(y)) => f1(saved(x, y)),
                        _ => dash(),
                    }
                }
            }),
        ));
        let err = |key: Rms| {
            move |_: &Comparison, r: &Run, b: &Run| match (after_settle_rms(r, key), after_settle_rms(b, key)) {
                (Some(x), Some(y)) => signed(change(x, y)),
                _ => dash(),
            }
        };
        rows.push(Row::Data(
            "  pos rms after settle change".into(),
            cell_for(&err(POS_RMS)),
        ));
        rows.push(Row::Data(
            "  att rms after settle change".into(),
            cell_for(&err(ATT_RMS)),
        ));
        rows.push(Row::Data(
            "  perturbed pos rms change".into(),
            cell_for(&|_, r, b| signed(change(r.core().perturbed.pos_rms_m, b.core().perturbed.pos_rms_m))),
        ));
        rows.push(Row::Data(
            "  verdict *".into(),
            cell_for(&|_, r, b| verdict(r, b).map(|v| v.text().to_string()).unwrap_or_else(dash)),
        ));
        for c in &of_kind {
            let r = &runs[c.run];
            let head = &heads[c.run];
            match c.baseline {
                None => {
                    let why = if kind == BaselineKind::EqualRate && c.want_ticks == 1 {
                        " (its mean interval after the settle time rounds to 1 tick)".to_string()
                    } else {
                        String::new()
                    };
                    notes.push(format!(
                        "{head}: no {} baseline (periodic-{}, same scenario, actuation and duration) among the runs given{why}: \
                         run `selftrig run --policy periodic --interval {}` to add it.",
                        kind.title(),
                        c.want_ticks,
                        c.want_ticks
                    ));
                    json_comps.push(json!({ "run": head, "baseline_kind": kind.key(), "want_interval_ticks": c.want_ticks, "baseline": Value::Null }));
                }
                Some(bi) => {
                    let b = &runs[bi];
                    let v = verdict(r, b);
                    let (ns, nb) = (scored(r).unwrap_or(f64::NAN), scored(b).unwrap_or(f64::NAN));
                    let (ps, pb) = (
                        after_settle_rms(r, POS_RMS).unwrap_or(f64::NAN),
                        after_settle_rms(b, POS_RMS).unwrap_or(f64::NAN),
                    );
                    let (as_, ab) = (
                        after_settle_rms(r, ATT_RMS).unwrap_or(f64::NAN),
                        after_settle_rms(b, ATT_RMS).unwrap_or(f64::NAN),
                    );
                    let facts = format!(
                        "{ns:.0} vs {nb:.0} samples, pos rms {:.2} vs {:.2} mm, att rms {:.2} vs {:.2} mrad after settle",
                        ps * 1e3,
                        pb * 1e3,
                        as_ * 1e3,
                        ab * 1e3
                    );
                    let line = match v {
                        Some(Verdict::Dominated) => format!(
                            "{head} is DOMINATED by {} ({}): it needs as many or more samples and tracks worse ({facts}).",
                            b.label(),
                            kind.title()
                        ),
                        Some(Verdict::Dominates) => {
                            format!("{head} dominates {} ({}): no more samples and no larger error ({facts}).", b.label(), kind.title())
                        }
                        Some(Verdict::TradeOff) => format!("{head} vs {} ({}): a trade-off ({facts}).", b.label(), kind.title()),
                        Some(Verdict::Mixed) => format!("{head} vs {} ({}): mixed ({facts}).", b.label(), kind.title()),
                        None => format!("{head} vs {}: incomplete summaries, no verdict.", b.label()),
                    };
                    notes.push(line);
                    if r.clock() != b.clock() {
                        notes.push(format!(
                            "{head} ran in {} clock, {} in {}: samples, messages, bytes and errors compare; CPU and latency do not.",
                            r.clock(),
                            b.label(),
                            b.clock()
                        ));
                    }
                    let pct = |f: &dyn Fn(&Run) -> Option<f64>| match (f(r), f(b)) {
                        (Some(x), Some(y)) => json!(saved(x, y)),
                        _ => Value::Null,
                    };
                    let same_clock = r.clock() == b.clock();
                    json_comps.push(json!({
                        "run": head,
                        "baseline_kind": kind.key(),
                        "want_interval_ticks": c.want_ticks,
                        "baseline": b.label(),
                        "baseline_dir": b.dir.display().to_string(),
                        "saved_pct": {
                            "samples": pct(&scored),
                            "messages": pct(&messages_total),
                            "bytes": pct(&bytes_total),
                            "cpu_sampler_controller": if same_clock { pct(&cpu_pair) } else { Value::Null },
                        },
                        "error_change_pct": {
                            "pos_rms_after_settle": change(ps, pb),
                            "att_rms_after_settle": change(as_, ab),
                        },
                        "verdict": v.map(|v| v.text()),
                    }));
                }
            }
        }
    }
    if comps.is_empty() {
        notes.push("no triggered run among the runs given: no savings to compute.".into());
    }

    let mut text = String::new();
    let name_w = rows
        .iter()
        .map(|r| if let Row::Data(n, _) = r { n.len() } else { 0 })
        .max()
        .unwrap_or(0);
    let widths: Vec<usize> = (0..runs.len())
        .map(|i| {
            rows.iter()
                .map(|r| if let Row::Data(_, v) = r { v[i].len() } else { 0 })
                .chain(std::iter::once(heads[i].len()))
                .max()
                .unwrap_or(0)
        })
        .collect();
    let _ = write!(text, "{:<name_w$}", "");
    for (h, w) in heads.iter().zip(&widths) {
        let _ = write!(text, "  {h:>w$}");
    }
    text.push('\n');
    for r in &rows {
        match r {
            Row::Section(s) => {
                let _ = writeln!(text, "{s}");
            }
            Row::Data(n, vals) => {
                let _ = write!(text, "{n:<name_w$}");
                for (v, w) in vals.iter().zip(&widths) {
                    let _ = write!(text, "  {v:>w$}");
                }
                text.push('\n');
            }
        }
    }
    text.push('\n');
    text.push_str(
        "* verdict: DOMINATED = the baseline needs no more samples and has a smaller pos AND att rms after the settle time\n\
         (steady and perturbed windows together); dominates = no more samples and no larger error; trade-off = fewer\n\
         samples for larger error (or the reverse). Samples and errors are both counted after the settle time (by sample\n\
         time); the equal-rate interval is that window's ticks / samples, rounded to whole ticks.\n\
         '-' = not measured (in-process `selftrig sim` summaries have no CPU, messages or latency).\n",
    );
    for n in &notes {
        let _ = writeln!(text, "- {n}");
    }
    let json_runs: Vec<Value> = runs
        .iter()
        .zip(&heads)
        .map(|(r, h)| {
            json!({
                "column": h,
                "dir": r.dir.display().to_string(),
                "label": r.label(),
                "clock": r.clock(),
                "policy": r.core().policy,
                "samples": r.core().samples,
                "messages": r.graph().map(|g| g.messages),
                "bytes": r.graph().map(|g| g.bytes),
                "cpu_s": r.graph().map(|g| g.cpu_s),
                "latency_ns": r.graph().map(|g| &g.latency_ns),
                "machine": r.graph().and_then(|g| g.machine),
                "machine_ratios": r.floor_ratios().map(|m| json!({
                    "sampler_wakeup_lateness": { "p50": m.sampler[0], "p99": m.sampler[1] },
                    "plant_step_overrun": { "p50": m.plant[0], "p99": m.plant[1] },
                    "goal": MACHINE_GOAL,
                    "holds": m.holds(),
                })),
                "all": r.core().all,
                "steady": r.core().steady,
                "perturbed": r.core().perturbed,
                "after_settle": { "pos_rms_m": after_settle_rms(r, POS_RMS), "att_rms_rad": after_settle_rms(r, ATT_RMS) },
            })
        })
        .collect();
    Rendered {
        text,
        json: json!({ "runs": json_runs, "comparisons": json_comps, "notes": notes }),
    }
}
