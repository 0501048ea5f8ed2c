#!/usr/bin/env bash
# Trains one teacher of the seed study over the multi-process runtime (learner + 2 actor
# processes) and evaluates it on 2048 episodes of the nominal task and of every shipped scenario.
#
# Usage: tools/seed-study.sh CONFIG SEED OUT
#   CONFIG  a training config with a [run] table (configs/teacher-seeds.toml, configs/teacher-seeds-previous.toml)
#   SEED    run.seed
#   OUT     the run directory (its evaluations: OUT/eval-TASK.json)
# The machine's load beside the run is the caller's to arrange and to record.
set -euo pipefail
if [ $# -ne 3 ]; then sed -n 's/^# Usage: //p' "$0"; exit 2; fi
config=$1 seed=$2 out=$3
quadtrack=${QUADTRACK:-target/release/quadtrack}
grep -q '^\[run\]' "$config" || { echo "$config has no [run] table" >&2; exit 2; }
mkdir -p "$(dirname "$out")"
seeded=$(mktemp --suffix=.toml)
trap 'rm -f "$seeded"' EXIT
sed "s/^\[run\]$/[run]\nseed = $seed/" "$config" > "$seeded"
"$quadtrack" train --config "$seeded" --out "$out" --run "seeds-$$"
"$quadtrack" eval --checkpoint "$out" --episodes 2048 --json "$out/eval-nominal.json" > /dev/null
for scenario in configs/scenarios/*.toml; do
    task=$(basename "$scenario" .toml)
    "$quadtrack" eval --checkpoint "$out" --episodes 2048 --scenario "$scenario" --json "$out/eval-$task.json" > /dev/null
done
