//! The text table of `selftrig bench latency` (without `--json`), read from
//! the same JSON values the `--json` output prints.

use super::json::{MACHINE_GOAL, TARGET_P50, TARGET_P99_BLOCK};
use super::{RawHop, GRAPH_HOP, HOPS};
use selftrig_runtime::probe::MachineFloor;
use selftrig_runtime::rt::RtRequest;
use serde_json::Value;

fn us(v: &Value) -> String {
    v.as_u64()
        .map(|ns| format!("{:.1}", ns as f64 / 1e3))
        .unwrap_or_else(|| "-".into())
}

fn f2(v: &Value) -> String {
    v.as_f64().map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into())
}

/// `p50/p99` of a percentile object, us.
fn pair(p: &Value) -> String {
    format!("{}/{}", us(&p["p50_ns"]), us(&p["p99_ns"]))
}

/// `p50/p99` of a ratio object.
fn rpair(r: &Value, p50: &str, p99: &str) -> String {
    format!("{}/{}", f2(&r[p50]), f2(&r[p99]))
}

pub(super) fn print_table(
    configs: &[Value],
    floors: &[(RtRequest, MachineFloor)],
    samples: u64,
    period_ns: u64,
    elapsed_s: f64,
) {
    for (r, f) in floors {
        let hold = if r.dma_latency_hold { ", dma hold" } else { "" };
        println!("{}{hold}", f.describe());
    }
    println!(
        "one-way latency, us; {samples} graph samples per configuration (periodic, every {:.0} ms); \
graph hop = {GRAPH_HOP}; raw paced = the same hop between processes placed alike, one exchange per tick, \
beside a plant-equivalent ticker; raw b2b = back to back",
        period_ns as f64 / 1e6
    );
    let quad = |p: &Value| {
        format!(
            "{}/{}/{}/{}",
            us(&p["p50_ns"]),
            us(&p["p99_ns"]),
            us(&p["p999_ns"]),
            us(&p["max_ns"])
        )
    };
    let dma = |c: &Value| {
        if c["dma_latency_hold"].as_bool().unwrap_or(false) {
            "yes"
        } else {
            "no"
        }
    };
    let measured = |c: &&Value| !c["skipped"].as_bool().unwrap_or(false) && c["error"].is_null();
    println!(
        "{:<5} {:>3} | {:>27} | {:>27} | {:>11} | {:>6} | {:>13} | {:>11} | {:>13}",
        "wait",
        "dma",
        "graph hop p50/p99/p999/max",
        "raw paced p50/p99/p999/max",
        "r paced",
        "target",
        "raw b2b",
        "r b2b",
        "graph e2e"
    );
    for c in configs {
        let wait = c["wait"].as_str().unwrap_or("?");
        if c["skipped"].as_bool().unwrap_or(false) {
            println!(
                "{wait:<5} {:>3} | skipped: {}",
                dma(c),
                c["reason"].as_str().unwrap_or("?")
            );
            continue;
        }
        if let Some(e) = c["error"].as_str() {
            println!("{wait:<5} {:>3} | failed: {e}", dma(c));
            continue;
        }
        println!(
            "{:<5} {:>3} | {:>27} | {:>27} | {:>11} | {:>6} | {:>13} | {:>11} | {:>13}",
            wait,
            dma(c),
            quad(&c["graph_hop"]),
            quad(&c["raw_paced"]),
            format!("{}/{}", f2(&c["ratio_p50_paced"]), f2(&c["ratio_p99_paced"])),
            if c["targets"]["met"].as_bool().unwrap_or(false) {
                "met"
            } else {
                "MISSED"
            },
            pair(&c["raw"]),
            format!("{}/{}", f2(&c["ratio_p50"]), f2(&c["ratio_p99"])),
            pair(&c["graph_e2e"]),
        );
    }
    println!();
    println!("every graph hop p50/p99 us against its raw counterpart (same payload, sender and receiver): raw paced (ratio), raw b2b (ratio)");
    println!(
        "{:<5} {:>3} | {:<22} | {:>13} | {:>26} | {:>26}",
        "wait", "dma", "hop", "graph", "raw paced (ratio)", "raw b2b (ratio)"
    );
    for c in configs.iter().filter(measured) {
        for (h, raw) in HOPS {
            let key = match raw {
                RawHop::Forward => "sample",
                RawHop::Command => "command",
                RawHop::Back => "schedule",
            };
            let r = &c["hop_ratios"][h];
            println!(
                "{:<5} {:>3} | {:<22} | {:>13} | {:>26} | {:>26}",
                c["wait"].as_str().unwrap_or("?"),
                dma(c),
                h,
                pair(&c["graph_hops"][h]),
                format!(
                    "{} ({})",
                    pair(&c["raw_detail"]["paced"][key]),
                    rpair(r, "p50_paced", "p99_paced")
                ),
                format!("{} ({})", pair(&c["raw_detail"]["b2b"][key]), rpair(r, "p50", "p99")),
            );
        }
    }
    println!();
    println!(
        "breakdown, p50/p99 us: the Sample hop raw beside the ticker but woken by its own timer (raw unread) and without the ticker (raw idle), \
graph hop over each; wake-up lateness (graph sampler, raw ping, machine) and tick overrun (graph plant, raw ticker), ratios to the machine floor"
    );
    println!(
        "{:<5} {:>3} | {:>13} | {:>11} | {:>13} | {:>11} | {:>13} | {:>13} | {:>13} | {:>11} | {:>13} | {:>13} | {:>11} | {:>13}",
        "wait",
        "dma",
        "raw unread",
        "r unread",
        "raw idle",
        "r idle",
        "machine",
        "smp late",
        "ping late",
        "smp/mach",
        "plant over",
        "ticker over",
        "plant/mach",
        "goal 1.5x"
    );
    for c in configs.iter().filter(measured) {
        let b = &c["breakdown"];
        let m = &c["machine"];
        println!(
            "{:<5} {:>3} | {:>13} | {:>11} | {:>13} | {:>11} | {:>13} | {:>13} | {:>13} | {:>11} | {:>13} | {:>13} | {:>11} | {:>13}",
            c["wait"].as_str().unwrap_or("?"),
            dma(c),
            pair(&c["raw_paced_unread"]),
            format!("{}/{}", f2(&c["ratio_p50_unread"]), f2(&c["ratio_p99_unread"])),
            pair(&c["raw_paced_idle"]),
            format!("{}/{}", f2(&c["ratio_p50_idle"]), f2(&c["ratio_p99_idle"])),
            format!("{}/{}", us(&m["p50_ns"]), us(&m["p99_ns"])),
            pair(&b["sampler_wakeup_lateness"]["graph"]),
            pair(&b["sampler_wakeup_lateness"]["raw_ping"]),
            rpair(&b["sampler_wakeup_lateness"]["graph_over_machine"], "p50", "p99"),
            pair(&b["plant_step_overrun"]["graph"]),
            pair(&b["plant_step_overrun"]["raw_ticker"]),
            rpair(&b["plant_step_overrun"]["graph_over_machine"], "p50", "p99"),
            if c["machine_goal"]["met"].as_bool().unwrap_or(false) {
                "holds"
            } else {
                "does not hold"
            },
        );
    }
    println!();
    println!(
        "targets: graph hop / raw paced p50 <= {TARGET_P50} (block and busy), p99 <= {TARGET_P99_BLOCK} (block); \
goal: sampler wake-up lateness and plant tick overrun <= {MACHINE_GOAL}x the machine floor at p50 and p99"
    );
    for c in configs.iter().filter(measured) {
        let label = format!(
            "{}{}",
            c["wait"].as_str().unwrap_or("?"),
            if dma(c) == "yes" { " dma" } else { "" }
        );
        for miss in c["targets"]["missed"].as_array().into_iter().flatten() {
            let p = miss["percentile"].as_str().unwrap_or("p50");
            println!(
                "  {label}: target MISSED at {p}: graph hop {} us / raw paced {} us = {} > {} \
(against raw unread {}, raw idle {}; see the breakdown)",
                us(&c["graph_hop"][format!("{p}_ns")]),
                us(&c["raw_paced"][format!("{p}_ns")]),
                f2(&miss["ratio"]),
                miss["max"],
                f2(&c[format!("ratio_{p}_unread")]),
                f2(&c[format!("ratio_{p}_idle")]),
            );
        }
        for miss in c["machine_goal"]["missed"].as_array().into_iter().flatten() {
            println!(
                "  {label}: machine goal not met: {} is {}x the floor",
                miss["what"].as_str().unwrap_or("?"),
                f2(&miss["ratio"]),
            );
        }
    }
    println!("took {elapsed_s:.1} s");
}
