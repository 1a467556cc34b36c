#!/usr/bin/env bash
# What recording costs: wall-clock runs with and without recording,
# interleaved in one invocation, per policy; prints each run's sampler +
# controller flight CPU and the recorder thread's CPU (summary.json), then
# the recorder's CPU against the recorded runs' and the unrecorded runs'
# sampler + controller CPU.
#
#   scripts/recording-cost.sh [REPS] [DURATION_S] [OUT]   (defaults: 3 20 runs/recording-cost)
set -euo pipefail
cd "$(dirname "$0")/.."
reps=${1:-3}
duration=${2:-20}
out=${3:-runs/recording-cost}
cargo build --release --quiet
bin=target/release/selftrig
mkdir -p "$out"
echo "machine: $(nproc) cores, $(uname -r); $(date -u +%FT%TZ)"
# The machine's own wake-up floor, in the same invocation (3 s).
"$bin" bench machine 2>/dev/null | sed 's/^/floor: /'
for rep in $(seq 1 "$reps"); do
  for policy in self-triggered periodic; do
    for record in recorded unrecorded; do
      dir="$out/$policy-$record-$rep"
      flag=()
      [ "$record" = unrecorded ] && flag=(--no-record)
      "$bin" run --clock wall --policy "$policy" --duration "$duration" --no-probe --json \
        --out "$dir" "${flag[@]}" > /dev/null 2> "$dir.stderr" || { echo "run failed: $dir" >&2; exit 1; }
    done
  done
done
python3 - "$out" "$reps" <<'EOF'
import json, sys
out, reps = sys.argv[1], int(sys.argv[2])
print(f"{'run':<30} {'samples':>8} {'smp+ctl s':>10} {'recorder s':>11} {'%':>6} {'kB/s':>7}")
for policy in ["self-triggered", "periodic"]:
    total = {"recorded": [0.0, 0.0], "unrecorded": [0.0, 0.0]}
    for rep in range(1, reps + 1):
        for record in ["recorded", "unrecorded"]:
            d = json.load(open(f"{out}/{policy}-{record}-{rep}/summary.json"))
            nodes = d["cpu_s"]["sampler"] + d["cpu_s"]["controller"]
            r = d.get("recording") or {}
            rec = r.get("cpu_s", 0.0)
            total[record][0] += nodes
            total[record][1] += rec
            pct = f"{100 * rec / nodes:.1f}" if r else ""
            kbs = f"{r['bytes_per_s'] / 1e3:.0f}" if r else ""
            print(f"{policy + ' ' + record + ' ' + str(rep):<30} {d['samples']:>8} {nodes:>10.3f} "
                  f"{f'{rec:.4f}' if r else '':>11} {pct:>6} {kbs:>7}")
    rec = total["recorded"][1]
    print(f"{policy}: recorder {rec:.3f} s = {100 * rec / total['recorded'][0]:.1f} % of the recorded runs' "
          f"sampler+controller CPU ({total['recorded'][0]:.3f} s), "
          f"{100 * rec / total['unrecorded'][0]:.1f} % of the unrecorded runs' ({total['unrecorded'][0]:.3f} s)")
EOF
