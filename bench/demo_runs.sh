#!/usr/bin/env bash
# The main job as a new user meets it, N times: a fresh clone of this repository, then
# `./scripts/demo.sh --duration D` with one busy core beside each run, for each D given.
# One line per run from its verdict.json: exit code, closed, commands from the law,
# the watchdog's share, |q_true - nominal| against the band, the simulator's lag, samples
# the recorder missed, CPU per process, and the regulation RMS the demo printed.
#
#   bench/demo_runs.sh [RUNS] [DURATION ...]      (default: 10 runs of 10 s and of 6 s)
set -u
runs=${1:-10}
shift || true
durations=("${@:-10 6}")
read -r -a durations <<<"${durations[*]}"
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
clone=$(mktemp -d /tmp/joint_observer_demo_runs.XXXX)
git clone -q "$repo" "$clone/jo"
cd "$clone/jo" || exit 1
echo "fresh clone $clone/jo at $(git log --oneline -1)"
./scripts/demo.sh --duration 1 >/dev/null 2>&1  # builds .venv: not a measured run
for duration in "${durations[@]}"; do
    for i in $(seq 1 "$runs"); do
        python3 -c 'while True: pass' &
        busy=$!
        ./scripts/demo.sh --duration "$duration" >run.log 2>&1
        rc=$?
        kill "$busy"
        wait "$busy" 2>/dev/null
        regulation=$(grep 'regulation RMS' run.log | awk '{print $NF}')
        verdict="$(find out -maxdepth 1 -name 'demo_*' | sort | tail -1)/verdict.json"
        .venv/bin/python - "$verdict" "$duration" "$i" "$rc" "$regulation" <<'PY'
import json
import sys

path, duration, i, rc, regulation = sys.argv[1:]
v = json.load(open(path, encoding='utf-8'))
cpu = ', '.join(f'{k} {c:.0f} %' for k, c in v['nodes_cpu'].items())
lag = v['simulator_lag_max']
deviation, band = (f'{x:.2e}' if x is not None else 'n/a'
                   for x in (v['max_deviation'][0], v['band'][0]))
print(f"{duration} s run {i}: exit {rc}, closed {v['closed']}, law "
      f"{v['sources'].get('ok', 0)}/{v['commands']}, watchdog {v['watchdog_share']:.2%}, "
      f"deviation {deviation} / band {band} rad, lag "
      f"{'n/a' if lag is None else f'{lag * 1e3:.0f} ms'}, missing {v['recorder_missing']}, "
      f"{cpu}, regulation RMS {regulation} rad", flush=True)
PY
    done
done
