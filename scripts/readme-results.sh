#!/usr/bin/env bash
# Regenerates every results table from the commands that produce them and
# writes them as markdown to docs/results.md (RESULTS=FILE to write
# elsewhere), each under the exact command that made it, with the machine
# and its wake-up floor on top: every figure is what the command printed in
# this one invocation (no best-of-several). The hand-written notes between
# `<!-- notes -->` and `<!-- /notes -->` in the file it replaces are kept
# (say there what changed since the previous figures, and why). The
# README's headline table quotes some of these figures: update it from
# the new page.
#
#   scripts/readme-results.sh      # about 90 minutes (root: bench link, its min-rate and vehicles)
#
# Environment: OUT=DIR keeps the run directories there (default: a fresh
# temporary directory, kept and named at the end); SOAK_S=N soak length in
# seconds (default 60); RENDER_ONLY=1 only formats the outputs already in
# OUT (no command runs); CARGO_TARGET_DIR as for cargo.
# Progress and the commands' own stderr go to stderr. Any failing command
# (a soak that FAILs included) stops the script with its exit code and names it.
set -Eeuo pipefail
cd "$(dirname "$0")/.."
trap 'rc=$?; echo "readme-results: FAILED (exit $rc): ${CURRENT:-$BASH_COMMAND}; outputs so far in ${OUT:-?}" >&2; exit $rc' ERR

command -v python3 >/dev/null || { echo "readme-results: needs python3 (formats the tables)" >&2; exit 1; }
echo "readme-results: building (release, with the link feature for bench link)" >&2
cargo build --release --features link --quiet >&2
BIN="${CARGO_TARGET_DIR:-$PWD/target}/release/selftrig"
OUT="${OUT:-$(mktemp -d /tmp/readme-results.XXXXXX)}"
SOAK_S="${SOAK_S:-60}"
mkdir -p "$OUT"
CMDS="$OUT/commands.txt"
if [ "${RENDER_ONLY:-0}" != 1 ]; then
: > "$CMDS"

# run KEY OUTFILE COMMAND...: runs COMMAND (selftrig's arguments), its stdout
# into OUTFILE, and records "KEY<TAB>selftrig ARGS" for the tables.
run() {
    local key=$1 file=$2
    shift 2
    printf '%s\tselftrig %s\n' "$key" "$*" >> "$CMDS"
    CURRENT="selftrig $*"
    echo "readme-results: $CURRENT" >&2
    "$BIN" "$@" > "$file"
    CURRENT=
}

start=$(date +%s)

# The design.
run design "$OUT/design.json" design --json
run design_exp "$OUT/design-exp.json" design --reference exp --lambda 0.706078 --json

# Tracking in process (paper-helix, 20 s). The equal-rate interval is the one
# the report derives from the self-triggered run (samples after the settle
# time, where the errors are scored), not one computed here.
run sim_hold "$OUT/sim-periodic-hold.json" sim --policy periodic --actuation hold --json
run sim_st "$OUT/sim-st.json" sim --json --out "$OUT/sim-st"
run sim_st_hold "$OUT/sim-st-hold.json" sim --actuation hold --json
run sim_report "$OUT/sim-st-report.json" report --json --no-plots "$OUT/sim-st"
EQ=$(python3 -c '
import json, sys
c = [c for c in json.load(open(sys.argv[1]))["comparisons"] if c["baseline_kind"] == "periodic_equal_rate"]
print(c[0]["want_interval_ticks"])' "$OUT/sim-st-report.json")
run sim_eq "$OUT/sim-periodic-eq.json" sim --policy periodic --interval "$EQ" --json
run sim_drift "$OUT/sim-drift.json" sim --policy drift-rate --json

# What command latency costs (sim clock: a command takes effect this long
# after its sample's tick starts).
for L in 0 500 1500; do
    run "lat_$L" "$OUT/sim-latency-$L.json" sim --policy periodic --command-latency-us "$L" --json
done

# The main job (what `cargo run --release` runs), then its report as JSON.
run main "$OUT/main.txt" run --out "$OUT/main"
run main_report "$OUT/main-report.json" report --json --no-plots "$OUT/main"

# Speed.
run bench_scheduler "$OUT/bench-scheduler.json" bench scheduler --json
run bench_sim "$OUT/bench-sim.json" bench sim --json
printf '%s\t%s\n' bench_nodes "cargo bench --bench nodes" >> "$CMDS"
CURRENT="cargo bench --bench nodes"
echo "readme-results: $CURRENT" >&2
# (with the link feature: cargo bench writes target/release/selftrig too,
# and bench link below needs that binary with the feature)
cargo bench --quiet --features link --bench nodes > "$OUT/bench-nodes.txt"
CURRENT=

# Latency against raw iceoryx2 (also measures the machine floor).
run bench_latency "$OUT/bench-latency.json" bench latency --json

# The trade-off sweep.
run sweep "$OUT/sweep.txt" sweep --quiet --out "$OUT/sweep"

# Held-out evaluation on the test seeds of the scenario families.
# The oracle (a two-rate schedule that knows the gusts) bounds any trigger.
run eval "$OUT/eval.txt" eval --seeds test --tol-grid 0.5,1,2,4,8,16 --oracle --out "$OUT/eval"

# Loops per graph: capacity per policy, ratio to periodic (its figure is
# copied to docs/img/ for the README). Three interleaved ramps (the median
# and the spread are printed), up to 512 loops, of periodic sampling every
# tick, the paper's policy, the recommended one, and periodic at the paper
# policy's equal rate (joined by the bench itself); the --spread variants
# of the bench's default set are left out here for time (about 30 minutes
# on the development VM).
run capacity "$OUT/capacity.txt" bench capacity --ramps 3 --max-loops 512 --policy self-triggered --policy adaptive --out "$OUT/capacity"
mkdir -p docs/img
cp "$OUT/capacity/capacity.png" docs/img/capacity.png

# Two sites over a shaped link (root, iproute2): each policy at each rate.
run link "$OUT/link.txt" bench link --out "$OUT/link"
cp "$OUT/link/link-bench.png" docs/img/link-bench.png
# The lowest rate each policy flies on (issue 20's headline), and how many
# vehicles fly through one 1 Mbit/s link; 10 s flights on gusty-hover, with
# a ladder of periodic baselines for "the best periodic at equal error".
LINK_POLICIES=periodic:1,periodic:2,periodic:4:horizon=10,periodic:1:horizon=10,self-triggered,self-triggered:horizon=10,adaptive:tol=0.5mm,adaptive:tol=0.5mm:horizon=10
run link_min_rate "$OUT/link-min-rate.txt" bench link --min-rate --seeds 3 --scenario gusty-hover --duration 10 --policies "$LINK_POLICIES" --out "$OUT/link-min-rate"
run link_vehicles "$OUT/link-vehicles.txt" bench link --vehicles 1mbit --max-vehicles 16 --scenario gusty-hover --duration 10 --policies "$LINK_POLICIES" --out "$OUT/link-vehicles"

# Two launchers, one per site, meeting over Zenoh TCP on loopback: the
# handshake and clock-offset estimate of two machines (the true offset here
# is 0, which checks the estimate against its bound).
# Both sites hold the same link key (every frame is authenticated with it).
PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
KEY="$OUT/link.key"
rm -f "$KEY"
"$BIN" link keygen "$KEY" >&2
printf '%s\t%s\n' two_ground "selftrig run --site ground --zenoh-connect tcp/127.0.0.1:$PORT --link-key KEY --json --out DIR" >> "$CMDS"
"$BIN" run --site ground --zenoh-connect "tcp/127.0.0.1:$PORT" --link-key "$KEY" --json --out "$OUT/two-ground" > "$OUT/two-ground.json" &
GROUND=$!
run two_vehicle "$OUT/two-vehicle.txt" run --site vehicle --zenoh-listen "tcp/127.0.0.1:$PORT" --link-key "$KEY" --no-probe --policy self-triggered --out "$OUT/two-vehicle"
CURRENT="selftrig run --site ground"
wait "$GROUND"
CURRENT=

# A short soak under random faults (the README's is 600 s; SOAK_S=600).
run soak "$OUT/soak.txt" soak --duration "$SOAK_S" --faults random --seed 11 --out "$OUT/soak"

elapsed=$(( $(date +%s) - start ))
echo "$elapsed" > "$OUT/elapsed_s"
echo "readme-results: all commands done in ${elapsed} s; run directories in $OUT" >&2
fi
elapsed=$(cat "$OUT/elapsed_s" 2>/dev/null || echo n/a)
CURRENT="formatting the tables (python3)"

TABLES="$OUT/tables.md"
python3 - "$OUT" "$elapsed" > "$TABLES" <<'PY'
import json, os, platform, re, subprocess, sys

out, elapsed = sys.argv[1], sys.argv[2]
cmds = dict(l.rstrip("\n").split("\t", 1) for l in open(os.path.join(out, "commands.txt")))


def load(name):
    with open(os.path.join(out, name)) as f:
        return json.load(f)


def get(d, *path, default=None):
    for k in path:
        if not isinstance(d, dict) or k not in d or d[k] is None:
            return default
        d = d[k]
    return d


def num(v, fmt="{:.2f}", scale=1.0):
    return "n/a" if v is None else fmt.format(v * scale)


def us(p, key):
    """A latency percentile in us from a percentile object with *_ns or bare keys."""
    v = get(p, key + "_ns")
    if v is None:
        v = get(p, key)
    return num(v, "{:.1f}", 1e-3)


def cmd(key):
    print(f"`{cmds[key]}`\n")


def table(head, rows):
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" if i == 0 else "---:" for i in range(len(head))) + "|")
    for r in rows:
        print("| " + " | ".join(str(c) for c in r) + " |")
    print()


def code(text):
    print("```text\n" + text.rstrip() + "\n```\n")


# The machine.
cpu = "n/a"
try:
    for line in open("/proc/cpuinfo"):
        if line.lower().startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
except OSError:
    pass
lat = load("bench-latency.json")
machine = lat.get("machine")
print("### Machine\n")
print(f"nproc {os.cpu_count()}, kernel {platform.release()}, CPU {cpu}; all commands took {elapsed} s.\n")
print("Machine floor (a cyclictest-like absolute-sleep loop placed as the plant, "
      "measured by `selftrig bench latency` in the same invocation as its table):\n")
if isinstance(machine, dict):
    table(["p50", "p99", "p99.9", "max", "count", "late periods"],
          [[us(machine, "p50") + " us", us(machine, "p99") + " us", us(machine, "p999") + " us",
            us(machine, "max") + " us", machine.get("count", "n/a"), machine.get("late_periods", "n/a")]])
else:
    print("n/a (this build of `selftrig bench latency --json` reports no `machine` object)\n")

# The design.
print("### The design\n")
cmd("design")
code(json.dumps(load("design.json"), indent=1))
cmd("design_exp")
code(json.dumps(load("design-exp.json"), indent=1))

# Tracking in process.
print("### Tracking, in process (paper-helix, 20 s)\n")
for k in ["sim_hold", "sim_st", "sim_st_hold", "sim_eq", "sim_drift"]:
    cmd(k)
rows = []
for k, f in [("sim_hold", "sim-periodic-hold.json"), ("sim_st", "sim-st.json"), ("sim_st_hold", "sim-st-hold.json"),
             ("sim_eq", "sim-periodic-eq.json"), ("sim_drift", "sim-drift.json")]:
    s = load(f)
    after = get(s, "steady", "samples", default=0) + get(s, "perturbed", "samples", default=0)
    rows.append([f"{s['label']} ({s['actuation']}), `{cmds[k].removeprefix('selftrig ')}`", s["samples"], after,
                 get(s, "perturbed", "samples"), num(get(s, "steady", "pos_rms_m"), scale=1e3) + " mm",
                 num(get(s, "perturbed", "pos_rms_m"), scale=1e3) + " mm",
                 num(get(s, "perturbed", "att_rms_rad"), "{:.1f}", 1e3) + " mrad"])
table(["run", "samples", "after settle", "in [onset, end]", "steady pos RMS", "perturbed pos RMS", "perturbed att RMS"], rows)
eq = re.search(r"--interval (\d+)", cmds["sim_eq"]).group(1)
print(f"The equal-rate interval, {eq} ticks, is the one `{cmds['sim_report']}` names for the self-triggered "
      "run (its samples after the settle time, where the errors are scored).\n")

# Latency cost.
print("### What command latency costs (sim clock, paper-helix, periodic 2 ms)\n")
lrows = []
for L in ["0", "500", "1500"]:
    s = load(f"sim-latency-{L}.json")
    lrows.append([f"`{cmds['lat_' + L]}`", L + " us", num(get(s, "perturbed", "pos_rms_m"), scale=1e3) + " mm",
                  num(get(s, "perturbed", "att_rms_rad"), "{:.2f}", 1e3) + " mrad"])
table(["command", "modelled latency", "perturbed pos RMS", "perturbed att RMS"], lrows)

# The main job.
print("### The process graph in real time (the main job)\n")
cmd("main")
rep = load("main-report.json")
runs = rep["runs"]
sums = {r["label"]: json.load(open(os.path.join(r["dir"], "summary.json"))) for r in runs}


def row(name, f):
    return [name] + [f(r, sums[r["label"]]) for r in runs]


def lat_cell(r, s, key):
    p = get(s, "latency_ns", key)
    if not p or not p.get("count"):
        return "-"
    return f"{us(p, 'p50')} / {us(p, 'p99')} us"


def misses(r, s):
    d = s.get("deadline_misses")
    return "-" if d is None else f"{d.get('plant', 'n/a')} / {d.get('sampler', 'n/a')} / {d.get('controller', 'n/a')}"


def cpu_pair(s):
    c = s.get("cpu_s") or {}
    return None if "sampler" not in c or "controller" not in c else c["sampler"] + c["controller"]


mb = lambda v: "-" if v is None else f"{v / 1e6:.2f} MB"
table(["", *[f"{r['label']} ({r['clock']})" for r in runs]], [
    row("samples", lambda r, s: s["samples"]),
    row("samples after settle (the verdict's window)", lambda r, s: get(s, "steady", "samples", default=0) + get(s, "perturbed", "samples", default=0)),
    row("messages (sample + command + schedule)", lambda r, s: get(s, "messages", "total", default="-")),
    row("bytes moved", lambda r, s: mb(get(s, "bytes", "total"))),
    row("CPU sampler + controller", lambda r, s: "-" if s.get("clock") != "wall" or cpu_pair(s) is None else f"{cpu_pair(s) * 1e3:.0f} ms"),
    row("CPU plant", lambda r, s: "-" if s.get("clock") != "wall" else num(get(s, "cpu_s", "plant"), "{:.0f}", 1e3) + " ms"),
    row("e2e latency p50 / p99", lambda r, s: lat_cell(r, s, "e2e") if s.get("clock") == "wall" else "-"),
    row("sampler wake-up lateness p50 / p99", lambda r, s: lat_cell(r, s, "sampler_wakeup_lateness") if s.get("clock") == "wall" else "-"),
    row("plant tick overrun p50 / p99", lambda r, s: lat_cell(r, s, "plant_step_overrun") if s.get("clock") == "wall" else "-"),
    row("machine floor p50 / p99 (probe before the run)", lambda r, s: f"{us(s['machine'], 'p50')} / {us(s['machine'], 'p99')} us" if isinstance(s.get("machine"), dict) else "n/a"),
    row("deadline misses (plant / sampler / controller)", lambda r, s: misses(r, s) if s.get("clock") == "wall" else "-"),
    row("pos / att RMS after the settle time", lambda r, s: f"{num(get(r, 'after_settle', 'pos_rms_m'), scale=1e3)} mm / {num(get(r, 'after_settle', 'att_rms_rad'), '{:.1f}', 1e3)} mrad"),
])
crows = []
for c in rep["comparisons"]:
    sv = c.get("saved_pct") or {}
    er = c.get("error_change_pct") or {}
    crows.append([c["run"], c.get("baseline") or "missing", num(sv.get("samples"), "{:.1f}"), num(sv.get("messages"), "{:.1f}"),
                  num(sv.get("cpu_sampler_controller"), "{:.1f}"), num(er.get("pos_rms_after_settle"), "{:+.1f}"),
                  num(er.get("att_rms_after_settle"), "{:+.1f}"), c.get("verdict") or "-"])
print(f"Savings and verdicts (`{cmds['main_report']}`; samples and errors after the settle time):\n")
table(["run", "baseline", "samples saved %", "messages saved %", "CPU saved %", "pos RMS change %", "att RMS change %", "verdict"], crows)

# Speed.
print("### Speed\n")
cmd("bench_scheduler")
sched = load("bench-scheduler.json")["results"]
keys = [k for k in sched[0] if k.endswith("_ns") or k.startswith("ratio")] if sched else []
table(["m_max", *keys, "decisions agree"], [[r["m_max"], *[num(r.get(k), "{:.4g}") for k in keys], r.get("decisions_agree")] for r in sched])
cmd("bench_sim")
table(["policy", "median s", "real-time factor (wall)", "real-time factor (CPU)", "us per tick"],
      [[r["policy"], num(r.get("median_s"), "{:.4f}"), num(r.get("rtf"), "{:.0f}"), num(r.get("cpu_rtf"), "{:.0f}"), num(r.get("us_per_tick"), "{:.2f}")]
       for r in load("bench-sim.json")["results"]])
cmd("bench_nodes")
nodes = []
name = None
for line in open(os.path.join(out, "bench-nodes.txt")):
    m = re.match(r"^(\S+/\S+)\s*(time:.*)?$", line.strip())
    if m and not line.strip().startswith("time:"):
        name = m.group(1)
    t = re.search(r"time:\s*\[(.*?)\]", line)
    if t and name:
        nodes.append([name, t.group(1)])
        name = None
table(["benchmark", "time [low estimate high]"], nodes)

# Latency.
print("### Latency against raw iceoryx2\n")
cmd("bench_latency")
lrows = []
for c in lat["configurations"]:
    if c.get("skipped"):
        lrows.append([c.get("wait"), c.get("dma_latency_hold"), "skipped: " + str(c.get("reason", "")), "", "", "", ""])
        continue
    hop, paced, b2b, e2e = c.get("graph_hop") or {}, c.get("raw_paced") or {}, c.get("raw") or {}, c.get("graph_e2e") or {}
    lrows.append([c.get("wait"), "yes" if c.get("dma_latency_hold") else "no",
                  f"{us(hop, 'p50')} / {us(hop, 'p99')} us", f"{us(paced, 'p50')} / {us(paced, 'p99')} us",
                  f"{num(c.get('ratio_p50_paced'))} / {num(c.get('ratio_p99_paced'))}",
                  f"{us(b2b, 'p50')} / {us(b2b, 'p99')} us", f"{num(c.get('ratio_p50'))} / {num(c.get('ratio_p99'))}",
                  f"{us(e2e, 'p50')} / {us(e2e, 'p99')} us"])
table(["wait", "dma hold", "graph hop p50 / p99", "raw paced p50 / p99", "ratio paced p50 / p99",
       "raw back-to-back p50 / p99", "ratio b2b p50 / p99", "graph e2e p50 / p99"], lrows)

# The sweep: its own summary, as printed.
print("### Trade-off sweep\n")
cmd("sweep")
code(open(os.path.join(out, "sweep.txt")).read())

# Held-out evaluation.
print("### Held-out evaluation (test seeds)\n")
cmd("eval")
code(open(os.path.join(out, "eval.txt")).read())

# Loops per graph.
print("### Loops per graph (capacity)\n")
cmd("capacity")
code(open(os.path.join(out, "capacity.txt")).read())
print("![capacity: p99 latency, control CPU and CPU per loop against the number of loops](docs/img/capacity.png)\n")

# Two sites.
print("### Two sites over a shaped link\n")
if "link" in cmds and os.path.exists(os.path.join(out, "link.txt")) and os.path.getsize(os.path.join(out, "link.txt")) > 0:
    cmd("link")
    code(open(os.path.join(out, "link.txt")).read())
    print("![link bench: tracking error and wire load against the link rate, per policy](docs/img/link-bench.png)\n")
else:
    print("Not in this run (`selftrig bench link` did not complete).\n")

for name, title in [("link_min_rate", "The lowest rate each policy flies on"), ("link_vehicles", "Vehicles through one 1 Mbit/s link")]:
    path = os.path.join(out, name.replace("_", "-") + ".txt")
    print("### " + title + "\n")
    if name in cmds and os.path.exists(path) and os.path.getsize(path) > 0:
        cmd(name)
        code(open(path).read())
    else:
        print("Not in this run (`selftrig bench link` did not complete).\n")

# Two launchers.
print("### Two launchers, one per site (loopback)\n")
print("`" + cmds["two_vehicle"] + "` with, started beside it, `" + cmds["two_ground"] + "`\n")
two = load("two-vehicle/summary.json")
ground = load("two-ground.json")
clock = get(two, "link", "bridges", "ground", "clock_offset", default={})
lat = two["latency_ns"]
us = lambda hop, p: "%.1f" % (get(lat, hop, p, default=0) / 1e3)
print("| run id (both sites) | samples | e2e p50/p99 us | network sample p50 us | network command p50 us | clock offset estimate us | its bound us | bytes to ground / to vehicle |")
print("|---|---:|---:|---:|---:|---:|---:|---:|")
print("| %s = %s | %d | %s / %s | %s | %s | %+.1f | %.1f | %d / %d |" % (
    two["run_id"], ground["run_id"], two["samples"], us("e2e", "p50"), us("e2e", "p99"),
    us("network_sample", "p50"), us("network_command", "p50"),
    clock.get("offset_ns", 0) / 1e3, clock.get("rtt_ns", 0) / 2e3,
    get(two, "link", "bytes", "to_ground", default=0), get(two, "link", "bytes", "to_vehicle", default=0)))
print()

# The soak.
print("### Soak\n")
cmd("soak")
code(open(os.path.join(out, "soak.txt")).read())
PY

# docs/results.md: a header, the kept notes, then the tables (their
# `###` sections become the page's `##`).
RESULTS="${RESULTS:-docs/results.md}"
CURRENT="writing $RESULTS"
python3 - "$TABLES" "$RESULTS" "$elapsed" "$OUT" <<'PY'
import datetime, os, re, sys

tables, results, elapsed, out = sys.argv[1:5]
notes = ""
if os.path.exists(results):
    m = re.search(r"<!-- notes -->\n(.*?)<!-- /notes -->", open(results).read(), re.S)
    if m:
        notes = m.group(1)
body = re.sub(r"^###", "##", open(tables).read(), flags=re.M).replace("(docs/img/", "(img/").replace(out, "$OUT")
day = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
with open(results + ".tmp", "w") as f:
    f.write("# Results\n\n")
    f.write(f"Everything on this page is the output of **one run** of `scripts/readme-results.sh` "
            f"(finished {day}, {elapsed} s), which runs every command below and writes each table under "
            "the exact command that made it. Paths under the script's output directory (`OUT=DIR`) are "
            "shown as `$OUT`. The machine's own wake-up floor comes first: wall-clock figures on a VM "
            "move by tens of percent between runs, and a busy host freezes the VM for up to ~100 ms, "
            "which no runtime can hide.\n\n")
    f.write("<!-- notes -->\n" + notes + "<!-- /notes -->\n\n")
    f.write(body)
os.replace(results + ".tmp", results)
print(f"readme-results: wrote {results}", file=sys.stderr)
PY
CURRENT=
