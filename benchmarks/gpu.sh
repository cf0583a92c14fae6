#!/usr/bin/env bash
# Every GPU figure in benchmarks/README.md from one command, on a machine with JAX (CUDA)
# and the project's dependencies importable (PYTHONPATH=$PWD); results go under $OUT
# (default benchmarks/results/gpu). Parts: planner, sweep, split, validate, profile, startup, warm (default: all;
# warm runs the Warp implementation too, which needs warp-lang: pip install 'mjxfall[warp]').
#
#   OUT=/tmp/gpu benchmarks/gpu.sh planner sweep
set -uo pipefail
out=${OUT:-benchmarks/results/gpu}
mkdir -p "$out"
parts=("$@")
[ ${#parts[@]} -eq 0 ] && parts=(planner sweep split validate profile startup warm)
mjxfall() { python -c 'import sys; from mjxfall.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"

for part in "${parts[@]}"; do
  case $part in
  planner)
    python -m benchmarks.planner --batch 262144 1048576 --max-call-batch 262144 \
      --numpy-pushes 20 --cache-dir .cache/jax-bench --profile-batch 4096 \
      --out "$out/planner-gpu.json"
    # The same kernel with _materialize forced on (the CPU's default; off on a GPU).
    python -m benchmarks.planner --batch 262144 --max-call-batch 262144 \
      --numpy-pushes 5 --no-lazy --materialize on --profile-batch 4096 \
      --out "$out/planner-gpu-materialize-on.json" ;;
  sweep)
    # A compile cache of its own (never the user's): the first run compiles into it empty, the second reads it.
    export MJXFALL_CACHE_DIR=$PWD/.cache/jax-sweep-10k
    rm -rf "$MJXFALL_CACHE_DIR" /tmp/sweep_10k_cold /tmp/sweep_10k_warm
    for run in cold warm; do
      start=$(date +%s.%N)
      mjxfall sweep benchmarks/sweep_10k.toml --out /tmp/sweep_10k_$run >"$out/sweep_10k-$run.log" 2>&1
      rc=$?
      end=$(date +%s.%N)
      tail -n 5 "$out/sweep_10k-$run.log"
      python - "$run" "$start" "$end" "$rc" /tmp/sweep_10k_$run "$out/sweep_10k-gpu.json" <<'PY'
import json, pathlib, sys
import pandas as pd
run, start, end, rc, folder, path = sys.argv[1:]
record = {"run": run, "wall_s": float(end) - float(start), "rc": int(rc)}
try:
    table = pd.read_parquet(folder)
    record["rows"] = len(table)
    for column in ("strategy", "baseline_status", "controller_status", "rescued", "harmed"):
        if column in table:
            record[column] = table[column].astype(str).value_counts().to_dict()
except Exception as error:  # the record says why instead
    record["read_error"] = repr(error)
target = pathlib.Path(path)
records = json.loads(target.read_text()) if target.exists() else []
records.append(record)
target.write_text(json.dumps(records, indent=2))
print(json.dumps(record))
PY
    done ;;
  split)
    # benchmarks/sweep_10k.toml's chunk stage by stage: a cold-cache process, then a warm-cache one.
    cache=$PWD/.cache/jax-split-10k
    rm -rf "$cache" "$out/sweep-split-gpu.json"
    for run in cold warm; do
      python -m benchmarks.sweep_split benchmarks/sweep_10k.toml --cache-dir "$cache" --label $run \
        --out "$out/sweep-split-gpu.json"
    done ;;
  validate)
    python -m benchmarks.validate --batch ${VALIDATE_BATCHES:-8192 16384} --c-max-batch 8192 \
      --cache-dir .cache/jax-bench --time-budget-s "${VALIDATE_BUDGET_S:-420}" \
      --out "$out/validate-gpu.json" ;;
  profile)
    # Where the bare step's time goes: model variants (fewer pairs, fewer iterations, no contact) vs C.
    python -m benchmarks.contact_profile --batch 8192 --out "$out/contact-profile-gpu.json" ;;
  startup)
    # New processes: an empty cache, the compilation cache alone, executables compiled and kept, then loaded.
    python benchmarks/startup.py benchmarks/sweep_10k.toml --out "$out/startup-gpu.json" ;;
  warm)
    # One process kept warm: the same sweep three times per implementation.
    python benchmarks/warm_process.py benchmarks/sweep_10k.toml --impl warp jax --runs 3 \
      --out "$out/warm-process-gpu.json" ;;
  *) echo "unknown part: $part (planner, sweep, split, validate, profile, startup, warm)" >&2; exit 2 ;;
  esac
done
