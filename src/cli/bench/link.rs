//! `selftrig bench link`: each policy through the shaped two-site link at
//! each rate (`selftrig run --link RATE`, one wall-clock graph per cell):
//! tracking, end-to-end latency, failsafe time and bytes on the wire, as a
//! table, CSV, JSON and a plot of error and wire load against the rate.

use crate::cli::common::{CliError, LoopOpts};
use crate::cli::run::{run_one, GraphOptions, RtArgs};
use crate::report::plots::style::{draw_legend, AXIS_DESC_SIZE, CAPTION_SIZE, C_GRAY, FONT, LABEL_SIZE, PALETTE};
use crate::report::plots::{save, Figure, PlotError};
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use selftrig_runtime::ipc::{Clock, WaitMode};
use selftrig_runtime::link::LinkRate;
use selftrig_runtime::scenario::PolicyKind;
use selftrig_runtime::summary::GraphSummary;
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;

pub const LINK_ABOUT: &str = "\
Fly each policy through the shaped two-site link at each rate: the graph of
`selftrig run --link RATE` (vehicle and ground in two network namespaces, a
token bucket on each direction of the veth, a Zenoh bridge per site), one
wall-clock run per policy and rate, in that order. Per run: samples, bytes
on the wire each way (the veth's counters: Zenoh, TCP/IP and Ethernet
included), packets dropped by the token bucket, end-to-end latency p50/p99
(sensor read to the plant's receipt of the command, across the link both
ways), perturbed-window position RMS and max, failsafe time. Writes
DIR/link-bench.{csv,json} and DIR/link-bench.{png,svg} (error and wire load
against the rate, one line per policy). Needs root, iproute2 and a build
with --features link. Takes (duration + ~3 s) per run.";

#[derive(Debug, Clone, Args)]
pub struct LinkBenchArgs {
    #[command(flatten)]
    pub closed_loop: LoopOpts,
    /// Link rates, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "250kbit,500kbit,1mbit,2mbit,5mbit,unlimited"
    )]
    pub rates: Vec<LinkRate>,
    /// Policies, comma-separated (periodic: every --interval ticks, 1 = 2 ms).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "periodic,self-triggered,adaptive"
    )]
    pub policies: Vec<PolicyKind>,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Output directory [default: runs/link-bench-<unix time>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the rows as JSON.
    #[arg(long)]
    pub json: bool,
}

/// One policy at one rate.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub rate: String,
    pub rate_bps: Option<u64>,
    pub policy: String,
    /// Why the run failed, if it did (the other fields are then empty).
    pub error: Option<String>,
    pub samples: u64,
    pub bytes_to_ground: u64,
    pub bytes_to_vehicle: u64,
    pub drops: u64,
    pub e2e_p50_us: f64,
    pub e2e_p99_us: f64,
    pub perturbed_pos_rms_mm: f64,
    pub perturbed_pos_max_mm: f64,
    pub failsafe_s: f64,
    pub bounded: bool,
}

impl Row {
    fn of(rate: LinkRate, policy: &str, s: &GraphSummary) -> Row {
        let link = s.facts.link.as_ref();
        let e2e = s.facts.latency_ns.get("e2e").copied().unwrap_or_default();
        Row {
            rate: rate.to_string(),
            rate_bps: rate.bps(),
            policy: policy.to_string(),
            error: None,
            samples: s.core.samples,
            bytes_to_ground: link.map_or(0, |l| l.bytes.to_ground),
            bytes_to_vehicle: link.map_or(0, |l| l.bytes.to_vehicle),
            drops: link.map_or(0, |l| l.drops),
            e2e_p50_us: e2e.p50 as f64 * 1e-3,
            e2e_p99_us: e2e.p99 as f64 * 1e-3,
            perturbed_pos_rms_mm: s.core.perturbed.pos_rms_m * 1e3,
            perturbed_pos_max_mm: s.core.perturbed.pos_max_m * 1e3,
            failsafe_s: s.facts.failsafe.total_s,
            bounded: s.core.bounded,
        }
    }

    fn failed(rate: LinkRate, policy: &str, error: String) -> Row {
        Row {
            rate: rate.to_string(),
            rate_bps: rate.bps(),
            policy: policy.to_string(),
            error: Some(error),
            samples: 0,
            bytes_to_ground: 0,
            bytes_to_vehicle: 0,
            drops: 0,
            e2e_p50_us: 0.0,
            e2e_p99_us: 0.0,
            perturbed_pos_rms_mm: 0.0,
            perturbed_pos_max_mm: 0.0,
            failsafe_s: 0.0,
            bounded: false,
        }
    }
}

const CSV_HEADER: &str = "rate,rate_bps,policy,error,samples,bytes_to_ground,bytes_to_vehicle,drops,e2e_p50_us,e2e_p99_us,perturbed_pos_rms_mm,perturbed_pos_max_mm,failsafe_s,bounded";

fn csv_line(r: &Row) -> String {
    format!(
        "{},{},{},{},{},{},{},{},{:.1},{:.1},{:.4},{:.4},{:.3},{}",
        r.rate,
        r.rate_bps.map(|b| b.to_string()).unwrap_or_default(),
        r.policy,
        r.error.as_deref().unwrap_or("").replace([',', '\n'], ";"),
        r.samples,
        r.bytes_to_ground,
        r.bytes_to_vehicle,
        r.drops,
        r.e2e_p50_us,
        r.e2e_p99_us,
        r.perturbed_pos_rms_mm,
        r.perturbed_pos_max_mm,
        r.failsafe_s,
        r.bounded
    )
}

fn table(rows: &[Row], duration_s: f64) -> String {
    let mut t = String::from(
        "| rate | policy | samples | kB/s to ground | kB/s to vehicle | drops | e2e p50 | e2e p99 | perturbed pos RMS | perturbed pos max | failsafe | bounded |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for r in rows {
        if let Some(e) = &r.error {
            t.push_str(&format!("| {} | {} | failed: {e} |\n", r.rate, r.policy));
            continue;
        }
        let kbs = |b: u64| b as f64 / duration_s / 1e3;
        t.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:.1} | {} | {:.0} us | {:.0} us | {:.2} mm | {:.2} mm | {:.2} s | {} |\n",
            r.rate,
            r.policy,
            r.samples,
            kbs(r.bytes_to_ground),
            kbs(r.bytes_to_vehicle),
            r.drops,
            r.e2e_p50_us,
            r.e2e_p99_us,
            r.perturbed_pos_rms_mm,
            r.perturbed_pos_max_mm,
            // The summary's sum of spans can come out as -0.00 for none.
            r.failsafe_s.max(0.0),
            if r.bounded { "yes" } else { "no" }
        ));
    }
    t
}

pub fn run_link_bench(a: LinkBenchArgs) -> Result<ExitCode, CliError> {
    super::super::link::check(
        Some(&selftrig_runtime::link::LinkSpec::Shaped(LinkRate::Unlimited)),
        Clock::Wall,
        WaitMode::Block,
        &[],
    )?;
    if a.closed_loop.policy.policy.is_some() {
        return Err(CliError::Usage(
            "bench link takes --policies (a list), not --policy".into(),
        ));
    }
    if a.closed_loop.loops.loops.is_some_and(|n| n != 1) {
        return Err(CliError::Usage(
            "bench link carries one loop: the bridges forward a single loop's services (drop --loops)".into(),
        ));
    }
    if a.rates.is_empty() || a.policies.is_empty() {
        return Err(CliError::Usage(
            "bench link needs at least one rate and one policy".into(),
        ));
    }
    let (scenario, _) = a.closed_loop.load(false)?;
    let root = a
        .out
        .clone()
        .unwrap_or_else(|| super::super::common::default_out_dir("link-bench"));
    std::fs::create_dir_all(&root).map_err(CliError::io("creating the output directory"))?;
    let mut rows = Vec::new();
    for &rate in &a.rates {
        for &kind in &a.policies {
            let mut opts = a.closed_loop.policy.clone();
            opts.policy = Some(kind);
            let policy = opts.resolve(&scenario)?;
            let label = policy.label();
            let o = GraphOptions {
                clock: Clock::Wall,
                wait: WaitMode::Block,
                rt: &a.rt,
                faults: &[],
                quiet: a.json,
                machine: None,
                link: Some(selftrig_runtime::link::LinkSpec::Shaped(rate)),
                // The bridges forward one loop's services.
                loops: Default::default(),
                record: true,
                record_run: false,
            };
            let dir = root.join(rate.to_string()).join(&label);
            // A policy that cannot fly a rate is a result, not the end of the bench.
            rows.push(match run_one(&scenario, policy, &o, dir) {
                Ok(s) => Row::of(rate, &label, &s),
                Err(e) => Row::failed(rate, &label, e.to_string()),
            });
        }
    }
    let csv: String = std::iter::once(CSV_HEADER.to_string())
        .chain(rows.iter().map(csv_line))
        .map(|l| l + "\n")
        .collect();
    std::fs::write(root.join("link-bench.csv"), csv).map_err(CliError::io("writing link-bench.csv"))?;
    selftrig_runtime::rundir::write_json(&root.join("link-bench.json"), &rows)
        .map_err(CliError::io("writing link-bench.json"))?;
    let fig = LinkFigure {
        rows: &rows,
        scenario: scenario.name.clone(),
        duration_s: scenario.duration_s,
    };
    save(&fig, &root).map_err(|e| CliError::Run(format!("plotting: {e}")))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows).expect("rows serialise"));
    } else {
        print!("{}", table(&rows, scenario.duration_s));
        println!("written: {}/link-bench.{{csv,json,png,svg}}", root.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// A panel's caption, y axis and value of a row.
type Metric<'a> = (&'static str, &'static str, Box<dyn Fn(&Row) -> f64 + 'a>);

/// `link-bench.{png,svg}`: perturbed position RMS (left) and bytes on the
/// wire per second, both directions (right), against the link rate; one
/// line per policy; `unlimited` drawn at 3x the fastest finite rate.
struct LinkFigure<'a> {
    rows: &'a [Row],
    scenario: String,
    duration_s: f64,
}

impl LinkFigure<'_> {
    fn x_of(&self, r: &Row) -> f64 {
        let fastest = self.rows.iter().filter_map(|r| r.rate_bps).max().unwrap_or(1_000_000);
        r.rate_bps.unwrap_or(fastest * 3) as f64 / 1e6
    }

    fn policies(&self) -> Vec<&str> {
        let mut p: Vec<&str> = Vec::new();
        for r in self.rows {
            if !p.contains(&r.policy.as_str()) {
                p.push(&r.policy);
            }
        }
        p
    }
}

impl Figure for LinkFigure<'_> {
    fn stem(&self) -> String {
        "link-bench".into()
    }

    fn title(&self) -> String {
        "Tracking and wire load against the link rate".into()
    }

    fn subtitle(&self) -> String {
        format!(
            "scenario {}, {} s per run, wall clock, vehicle and ground in two network namespaces; rightmost point: unlimited",
            self.scenario, self.duration_s
        )
    }

    fn size(&self) -> (u32, u32) {
        (1400, 650)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<(), PlotError>
    where
        DB::ErrorType: 'static,
    {
        let ok: Vec<&Row> = self.rows.iter().filter(|r| r.error.is_none()).collect();
        let xs: Vec<f64> = ok.iter().map(|r| self.x_of(r)).collect();
        let (x0, x1) = (
            xs.iter().copied().fold(f64::INFINITY, f64::min).min(1.0) * 0.7,
            xs.iter().copied().fold(0.0, f64::max).max(1.0) * 1.4,
        );
        let kbs = |r: &Row| (r.bytes_to_ground + r.bytes_to_vehicle) as f64 / self.duration_s / 1e3;
        let panels = area.split_evenly((1, 2));
        let series: [Metric; 2] = [
            (
                "perturbed-window position RMS",
                "position RMS [mm]",
                Box::new(|r: &Row| r.perturbed_pos_rms_mm),
            ),
            (
                "bytes on the wire, both directions",
                "kB/s",
                Box::new(move |r: &Row| kbs(r)),
            ),
        ];
        for (k, (panel, (caption, y_desc, value))) in panels.iter().zip(series.iter()).enumerate() {
            let ys: Vec<f64> = ok.iter().map(|r| value(r)).filter(|v| *v > 0.0).collect();
            let (y0, y1) = (
                ys.iter().copied().fold(f64::INFINITY, f64::min).min(1.0) * 0.7,
                ys.iter().copied().fold(0.0, f64::max).max(1.0) * 1.5,
            );
            let mut chart = ChartBuilder::on(panel)
                .caption(*caption, (FONT, CAPTION_SIZE))
                .margin(14)
                .x_label_area_size(45)
                .y_label_area_size(65)
                .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("link rate [Mbit/s]")
                .y_desc(*y_desc)
                .label_style((FONT, LABEL_SIZE))
                .axis_desc_style((FONT, AXIS_DESC_SIZE))
                .draw()?;
            for (i, p) in self.policies().into_iter().enumerate() {
                let color = PALETTE[i % PALETTE.len()];
                let mut pts: Vec<(f64, f64)> = ok
                    .iter()
                    .filter(|r| r.policy == p)
                    .map(|r| (self.x_of(r), value(r)))
                    .filter(|(_, y)| *y > 0.0)
                    .collect();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                chart
                    .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))?
                    .label(p.to_string())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
                chart.draw_series(pts.into_iter().map(|pt| Circle::new(pt, 4, color.filled())))?;
            }
            if k == 1 {
                // What one direction of the link can carry.
                let mut cap: Vec<(f64, f64)> = ok
                    .iter()
                    .filter_map(|r| r.rate_bps.map(|b| (b as f64 / 1e6, b as f64 / 8.0 / 1e3)))
                    .collect();
                cap.sort_by(|a, b| a.0.total_cmp(&b.0));
                cap.dedup();
                chart
                    .draw_series(DashedLineSeries::new(cap, 6, 4, C_GRAY.stroke_width(2)))?
                    .label("link capacity, one direction")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], C_GRAY.stroke_width(2)));
            }
            if let Some(x) = ok.iter().find(|r| r.rate_bps.is_none()).map(|r| self.x_of(r)) {
                chart.draw_series(std::iter::once(Text::new(
                    "unlimited",
                    (x * 0.8, y0 * 1.15),
                    (FONT, LABEL_SIZE).into_font(),
                )))?;
            }
            draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    }
}
