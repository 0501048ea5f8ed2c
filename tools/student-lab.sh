#!/usr/bin/env bash
# The student lab: a tiny tracking task (no obstacles, slow target, 100-step episodes, a 16 x 12
# camera) on which a teacher trains in seconds and a student in under a minute, to compare the
# variant PPO's ingredients on many seeds. For each seed: a tiny teacher (120k steps, cached),
# then the student variant (80k steps, serial runner) with the policy alone evaluated every 10
# updates; prints the ε-mixed training return (first and last 5 updates), each evaluation, the
# largest approx KL and the entropy.
#
#   tools/student-lab.sh VARIANT SEED...     (VARIANT: a file name in configs/lab/variants/)
#
# Output under runs/lab/. Needs a release build (`cargo build --release -p orchestrator`).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
Q="$ROOT/target/release/quadtrack"
LAB="$ROOT/configs/lab"
variant="$1"; shift
for seed in "$@"; do
  out="$ROOT/runs/lab/$variant-s$seed"; teacher="$ROOT/runs/lab/teacher-s$seed"
  rm -rf "$out"; mkdir -p "$out"
  sed "s/^seed = 3$/seed = $seed/" "$LAB/tiny-teacher.toml" > "$out/teacher.toml"
  { sed "s/^seed = 3$/seed = $seed/" "$LAB/tiny-student.toml"; cat "$LAB/variants/$variant.toml"; } > "$out/student.toml"
  if [[ ! -f "$teacher/state.json" ]]; then
    "$Q" train --in-process --config "$out/teacher.toml" --out "$teacher" > "$teacher.log" 2>&1
  fi
  "$Q" train --in-process --stage student --teacher "$teacher" --config "$out/student.toml" --out "$out/run" > "$out/run.log" 2>&1
  python3 - "$out/run/curve.csv" "$variant" "$seed" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
train = [float(r["mean_return"]) for r in rows if r["mean_return"]]
evals = [float(r["eval_return"]) for r in rows if r["eval_return"]]
kl = max(float(r["approx_kl"]) for r in rows)
ent = [float(r["entropy"]) for r in rows]
print(f"{sys.argv[2]:26s} seed {sys.argv[3]}  train {sum(train[:5])/5:6.2f} -> {sum(train[-5:])/5:6.2f}  "
      f"alone {' '.join(f'{e:.1f}' for e in evals)}  kl_max {kl:.3g}  entropy {ent[0]:.2f} -> {ent[-1]:.2f}")
PY
done
