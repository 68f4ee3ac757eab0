#!/usr/bin/env bash
# Do two versions of mapl give the same numbers? Four short runs (mapl, lapp on waves, llm-reward with the example
# function, a paper-preset stairs config with the potential-difference fixes) with each version's source, then
# their config.yaml files and metrics.csv rows compared (wall-clock columns aside).
#   git worktree add /tmp/before REV && benchmarks/same_numbers.sh /tmp/before/src src
set -euo pipefail
[ $# -eq 2 ] || { echo "usage: $0 OLD_SRC_DIR NEW_SRC_DIR" >&2; exit 2; }
root=$(cd "$(dirname "$0")/.." && pwd)
py="$root/.venv/bin/python"
out=$(mktemp -d)
runs() {  # $1: source folder, $2: output folder
    local src
    src=$(cd "$1" && pwd)
    (
        cd "$out"
        export PYTHONPATH="$src" OMP_NUM_THREADS=1
        common=(--threads 1 --no-progress --seed 0)
        "$py" -m mapl.cli train --method mapl --num-envs 32 --iterations 3 --update-every 2 --initial-pairs 20 \
            --pairs-per-update 20 --buffer-size 100 "${common[@]}" --out "$2/mapl"
        "$py" -m mapl.cli train --method lapp --terrain waves --num-envs 32 --iterations 1 --initial-pairs 20 \
            --buffer-size 100 "${common[@]}" --out "$2/lapp"
        "$py" -m mapl.cli train --method llm-reward --reward-code "$root/examples/reward_code_example.py" \
            --num-envs 32 --iterations 1 "${common[@]}" --out "$2/llm"
        "$py" -m mapl.cli train --method mapl --terrain stairs --preset paper --num-envs 16 --iterations 0 \
            --reward-mode potential --set mapl.privileged_critic=true --set mapl.terminal_potential=zero \
            "${common[@]}" --out "$2/pd"
    ) > "$out/$(basename "$2").log" 2>&1 || { echo "runs with $1 failed: $out/$(basename "$2").log" >&2; exit 1; }
}
runs "$1" "$out/old"
runs "$2" "$out/new"
"$py" - "$out" <<'PY'
import csv, sys
from pathlib import Path

out, same = Path(sys.argv[1]), True
for run in ("mapl", "lapp", "llm", "pd"):
    old, new = out / "old" / run, out / "new" / run
    if (old / "config.yaml").read_text() != (new / "config.yaml").read_text():
        print(f"{run}: config.yaml differs"); same = False
    if (old / "metrics.csv").is_file():
        a, b = (list(csv.DictReader((d / "metrics.csv").open())) for d in (old, new))
        cells = [(i, k) for i, (x, y) in enumerate(zip(a, b)) for k in x if "time" not in k and x[k] != y.get(k)]
        if len(a) != len(b) or cells:
            print(f"{run}: metrics differ ({len(a)} vs {len(b)} rows; cells {cells[:5]})"); same = False
print("same numbers" if same else f"different numbers (runs in {out})")
sys.exit(0 if same else 1)
PY
