#!/usr/bin/env bash
# Wall clock from the command's start until a run's linear tracking (mean of 10 iterations) first reaches 0.7,
# then the run is stopped. Issue 13, target 8; run it on a quiet machine.
#   benchmarks/time_to_walk.sh                                  # the expert on the plane, seed 0
#   benchmarks/time_to_walk.sh --method mapl --seed 1           # any other `mapl train` arguments
set -euo pipefail
cd "$(dirname "$0")/.."
out=$(mktemp -d /tmp/time-to-walk.XXXX)
start=$(date +%s.%N)
.venv/bin/mapl train --method expert --terrain plane --seed 0 --iterations 400 --no-progress "$@" --out "$out/run" \
    > "$out/train.log" 2>&1 &
pid=$!
while kill -0 "$pid" 2>/dev/null; do
  sleep 2
  [ -f "$out/run/metrics.csv" ] || continue
  hit=$(.venv/bin/python - "$out/run/metrics.csv" <<'P'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
t = [float(r["lin_vel_tracking"]) for r in rows]
hit = next((rows[i] for i in range(9, len(t)) if sum(t[i - 9 : i + 1]) / 10 >= 0.7), None)
print(f"iteration {hit['iteration']}, {int(hit['env_steps']) / 1e6:.2f} M env steps, {hit['wall_time_s']} s training" if hit else "")
P
)
  if [ -n "$hit" ]; then
    echo "tracking 0.7 (mean of 10 iterations) at $hit; $(.venv/bin/python -c "print(round($(date +%s.%N) - $start, 1))") s from the command's start"
    kill "$pid"
    exit 0
  fi
done
echo "the run ended without reaching 0.7 (log: $out/train.log)"
exit 1
