//! The report of one or more finished runs: a comparison table (samples,
//! messages, bytes, CPU per process, latency percentiles, tracking error per
//! window, savings against both fair baselines) and per-run plots.
//!
//! A directory given to [`report`] is either a run directory (it holds
//! summary.json) or a parent of run directories, such as what `selftrig run`
//! writes (`DIR/self-triggered`, `DIR/periodic-1`, `DIR/periodic-N`).
//!
//! ```text
//! selftrig run --out runs/a           # three runs, then this report
//! selftrig report runs/a runs/b/periodic-3 --out plots/
//! ```

pub mod data;
pub mod plots;
pub mod table;

use data::Run;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// What can go wrong reading runs for a report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{0}: no run directory (no summary.json) there or in its subdirectories")]
    NoRuns(PathBuf),
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
    #[error("{path}: {detail}")]
    Parse { path: PathBuf, detail: String },
}

impl ReportError {
    pub fn io(context: impl Into<String>) -> impl FnOnce(std::io::Error) -> ReportError {
        let context = context.into();
        move |source| ReportError::Io { context, source }
    }
}

/// Report options.
#[derive(Debug, Clone)]
pub struct Options {
    /// Where plots go: `None` writes each run's into `<run dir>/plots/`;
    /// `Some(dir)` writes into `dir` (one run) or `dir/<label>/` (several).
    pub plot_dir: Option<PathBuf>,
    /// Draw the plots at all.
    pub plots: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            plot_dir: None,
            plots: true,
        }
    }
}

/// A finished report.
#[derive(Debug, Clone)]
pub struct Output {
    /// The comparison table with its footnotes, as printed.
    pub text: String,
    /// The same as JSON, with the plot files.
    pub json: Value,
    /// Plots that could not be drawn, one line each.
    pub warnings: Vec<String>,
}

/// Every run directory under `dirs`, in a stable order: per parent, the
/// triggered runs first, then periodic runs by interval.
pub fn discover(dirs: &[PathBuf]) -> Result<(Vec<Run>, Vec<String>), ReportError> {
    let mut runs = Vec::new();
    let mut warnings = Vec::new();
    for d in dirs {
        let mut found = Vec::new();
        collect(d, 0, &mut found, &mut warnings)?;
        if found.is_empty() {
            return Err(ReportError::NoRuns(d.clone()));
        }
        let mut loaded = found.iter().map(|p| Run::load(p)).collect::<Result<Vec<_>, _>>()?;
        loaded.sort_by_key(|r| {
            (
                r.dir.parent().map(Path::to_path_buf),
                r.is_periodic(),
                r.interval_ticks().unwrap_or(0),
                r.label().to_string(),
            )
        });
        for r in loaded {
            let canon = std::fs::canonicalize(&r.dir).unwrap_or_else(|_| r.dir.clone());
            if !runs
                .iter()
                .any(|x: &Run| std::fs::canonicalize(&x.dir).unwrap_or_else(|_| x.dir.clone()) == canon)
            {
                runs.push(r);
            }
        }
    }
    Ok((runs, warnings))
}

fn collect(dir: &Path, depth: usize, out: &mut Vec<PathBuf>, warnings: &mut Vec<String>) -> Result<(), ReportError> {
    if dir.join(selftrig_runtime::rundir::SUMMARY_FILE).is_file() {
        out.push(dir.to_path_buf());
        return Ok(());
    }
    if dir.join("INCOMPLETE.json").is_file() {
        warnings.push(format!(
            "{}: incomplete run (INCOMPLETE.json, no summary.json), skipped",
            dir.display()
        ));
        return Ok(());
    }
    if depth >= 3 {
        return Ok(());
    }
    let entries = std::fs::read_dir(dir).map_err(ReportError::io(format!("reading {}", dir.display())))?;
    let mut subdirs: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    subdirs.sort();
    for s in subdirs {
        if s.file_name().is_some_and(|n| n == "plots") {
            continue;
        }
        collect(&s, depth + 1, out, warnings)?;
    }
    Ok(())
}

/// Plot directory of run `r` among `n` runs.
fn plot_dir_of(opts: &Options, r: &Run, n: usize) -> PathBuf {
    match &opts.plot_dir {
        None => r.dir.join("plots"),
        Some(d) if n == 1 => d.clone(),
        Some(d) => {
            let (parent, mut name) = r.dir_names();
            if name.is_empty() {
                name = r.label().to_string();
            }
            d.join(if parent.is_empty() {
                name
            } else {
                format!("{parent}-{name}")
            })
        }
    }
}

/// Compare the runs under `dirs` and draw their plots.
pub fn report(dirs: &[PathBuf], opts: &Options) -> Result<Output, ReportError> {
    let (runs, mut warnings) = discover(dirs)?;
    let rendered = table::render(&runs);
    let mut plots = Vec::new();
    let mut plot_dirs = Vec::new();
    if opts.plots {
        for r in &runs {
            let dir = plot_dir_of(opts, r, runs.len());
            match plots::RunData::load(r) {
                Ok(data) => match data.save_all(&dir) {
                    Ok(files) => {
                        plots.extend(files);
                        plot_dirs.push(dir);
                    }
                    Err(e) => warnings.push(format!("{}: plots not drawn: {e}", r.dir.display())),
                },
                Err(e) => warnings.push(format!("{}: plots not drawn: {e}", r.dir.display())),
            }
        }
    }
    let mut text = rendered.text;
    for d in &plot_dirs {
        let names: Vec<String> = plots
            .iter()
            .filter(|p| p.parent() == Some(d.as_path()) && p.extension().is_some_and(|e| e == "png"))
            .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().to_string()))
            .collect();
        text.push_str(&format!("plots: {}/{{{}}}.{{png,svg}}\n", d.display(), names.join(",")));
    }
    let mut json = rendered.json;
    json["plots"] = json!(plots.iter().map(|p| p.display().to_string()).collect::<Vec<_>>());
    json["warnings"] = json!(warnings);
    Ok(Output { text, json, warnings })
}
