#!/usr/bin/env bash
# The simulation protocol (docs/design.md §7, issue D) against one local service that hosts the
# shipped default and every ablation variant, then the report.
#
#   benchmarks/protocol.sh                       # igsf + task_agnostic x10, the rest x2
#   benchmarks/protocol.sh igsf:10 random:2      # chosen methods and trials per pair
#   WORKERS=2 RUNS=/tmp/runs REPORT=reports benchmarks/protocol.sh
#
# Runs are resumable: rerun the same command and finished trials are skipped. Result
# folders go to $RUNS/<method> (trial logs, not committed), the report to $REPORT.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
RUNS=${RUNS:-runs/protocol}
REPORT=${REPORT:-reports}
WORKERS=${WORKERS:-2}
PORT=${PORT:-8765}
W=model/weights
METHODS=("$@")
if [ ${#METHODS[@]} -eq 0 ]; then
  METHODS=(igsf:10 task_agnostic:10 stability_only:2 affordance_only:2 random:2 no_refine:2
           igsf_ablation:2 no_affordance:2 no_attention:2 single_stream:2 no_multitask:2)
fi
# Hosted variants (Table 3's task-agnostic baseline and Table 6's ablations), when shipped.
models="{"
for pair in task_agnostic:igsf_compact_task_agnostic_ablation ablation_full:igsf_compact_ablation \
            no_attention:igsf_compact_no_attention_ablation single_stream:igsf_compact_single_stream_ablation \
            no_multitask:igsf_compact_no_multitask_ablation; do
  f=$W/${pair#*:}.safetensors
  [ -f "$f" ] && models+="\"${pair%%:*}\": \"$f\", "
done
models="${models%, }}"
mkdir -p "$RUNS"
echo "hosting: default $W/igsf_compact.safetensors + $models" >&2
IGSF_MODELS="$models" IGSF_TORCH_THREADS=1 IGSF_GRPC_PORT=0 \
  "$BIN/igsf" serve --host 127.0.0.1 --port "$PORT" --grpc-port 0 > "$RUNS/server.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null; wait $server 2>/dev/null || true' EXIT
for _ in $(seq 120); do
  curl -sf "http://127.0.0.1:$PORT/readyz" >/dev/null && break
  kill -0 $server 2>/dev/null || { cat "$RUNS/server.log" >&2; exit 1; }
  sleep 1
done
for mt in "${METHODS[@]}"; do
  m=${mt%%:*}; n=${mt#*:}
  echo "== $m x$n $(date +%T)" >&2
  "$BIN/igsf-harness" run --server "http://127.0.0.1:$PORT" --method "$m" --trials "$n" \
    --workers "$WORKERS" --out "$RUNS/$m" || echo "== $m failed (see above); going on" >&2
done
# the label ceiling of the test objects, when it has been counted (igsf-data ceiling)
ceiling=()
[ -f "$REPORT/label_ceiling.json" ] && ceiling=(--ceiling "$REPORT/label_ceiling.json")
"$BIN/igsf-harness" report "$RUNS"/*/ --out "$REPORT" "${ceiling[@]}"
