#!/usr/bin/env bash
# The README's test command, N times on a fresh clone of this repository's
# HEAD, each under `stress-ng --cpu 2` (both cores of the 2-core VM busy
# at SCHED_OTHER); prints each run's verdict and wall time, then how many
# passed. The clone is built once before the load starts (the runs test,
# they do not time the build). Needs stress-ng (`apt-get install
# stress-ng`).
#
#   scripts/suite-under-load.sh [RUNS] [WORKDIR]   (defaults: 5, a new temporary directory)
set -euo pipefail
runs=${1:-5}
work=${2:-$(mktemp -d)}
repo=$(cd "$(dirname "$0")/.." && pwd)
command -v stress-ng > /dev/null || { echo "error: stress-ng is not installed (apt-get install stress-ng)" >&2; exit 2; }
clone="$work/clone"
rm -rf "$clone"
git clone --quiet "$repo" "$clone"
cd "$clone"
echo "fresh clone of $(git rev-parse --short HEAD) in $clone; $(nproc) cores, $(uname -r)"
test_command=(cargo test --workspace --release --features link)
"${test_command[@]}" --no-run --quiet 2> "$work/build.log" || { echo "build failed: $work/build.log" >&2; exit 1; }
passed=0
for run in $(seq 1 "$runs"); do
  stress-ng --cpu 2 --quiet &
  load=$!
  start=$(date +%s)
  if SELFTRIG_STRICT=1 "${test_command[@]}" --no-fail-fast > "$work/run-$run.log" 2>&1; then
    verdict=pass
    passed=$((passed + 1))
  else
    verdict="FAIL: $(grep -E '^test .* FAILED$|^    [a-z_]+$' "$work/run-$run.log" | tr '\n' ' ')"
  fi
  kill "$load"
  wait "$load" 2> /dev/null || true
  echo "run $run: $verdict ($(($(date +%s) - start)) s, $work/run-$run.log)"
done
echo "$passed of $runs passed under stress-ng --cpu 2"
