#!/usr/bin/env bash
# How tracking degrades with the delay from a sample to its command taking
# effect, per policy: one in-process `selftrig sim` per (policy, delay),
# deterministic (sim clock, `--command-latency-us`), printed as a markdown
# table of perturbed position RMS and samples. It separates what a link's
# delay costs every policy from what its rate costs: a policy that tracks
# finely with no delay loses most of its edge at a millisecond, sampling
# often or not (docs/two-sites.md, "What limits vehicles per link").
#
#   scripts/delay-sweep.sh                 # about 1 minute
#
# Environment: SCENARIO (default gusty-hover), DURATION_S (10), HORIZON
# (10: every policy sends 10-tick commands, as over a link), DELAYS_US
# (space-separated, default "0 500 1000 2000 4000"), POLICIES (`;`-separated
# `selftrig sim` policy arguments), CARGO_TARGET_DIR as for cargo.
set -Eeuo pipefail
cd "$(dirname "$0")/.."
command -v python3 >/dev/null || { echo "delay-sweep: needs python3 (formats the table)" >&2; exit 1; }
SCENARIO="${SCENARIO:-gusty-hover}"
DURATION_S="${DURATION_S:-10}"
HORIZON="${HORIZON:-10}"
DELAYS_US="${DELAYS_US:-0 500 1000 2000 4000}"
POLICIES="${POLICIES:-periodic --interval 1;periodic --interval 3;periodic --interval 5;self-triggered;adaptive --tol-pos 0.0005;adaptive --tol-pos 0.001}"
cargo build --release --quiet >&2
BIN="${CARGO_TARGET_DIR:-$PWD/target}/release/selftrig"
TMP="$(mktemp -d /tmp/delay-sweep.XXXXXX)"
trap 'rm -rf "$TMP"' EXIT

echo "\`scripts/delay-sweep.sh\`: $SCENARIO, ${DURATION_S} s, --horizon $HORIZON, in process (sim clock)"
echo
IFS=';' read -r -a policies <<< "$POLICIES"
n=0
for p in "${policies[@]}"; do
    for d in $DELAYS_US; do
        # shellcheck disable=SC2086 # a policy is several arguments
        "$BIN" sim -s "$SCENARIO" --policy $p --horizon "$HORIZON" --duration "$DURATION_S" \
            --command-latency-us "$d" --json > "$TMP/$n-$d.json"
    done
    echo "$p" > "$TMP/$n.policy"
    n=$((n + 1))
done
python3 - "$TMP" "$n" $DELAYS_US <<'EOF'
import json, sys
tmp, n, delays = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
print("| policy |" + "".join(f" {d} us |" for d in delays))
print("|---|" + "---:|" * len(delays))
for i in range(n):
    policy = open(f"{tmp}/{i}.policy").read().strip()
    cells = []
    for d in delays:
        s = json.load(open(f"{tmp}/{i}-{d}.json"))
        cells.append(f"{s['perturbed']['pos_rms_m'] * 1e3:.3f} mm / {s['samples']}")
    print(f"| `{policy}` | " + " | ".join(cells) + " |")
print()
print("Each cell: perturbed position RMS / samples, with that delay from sample to command.")
EOF
