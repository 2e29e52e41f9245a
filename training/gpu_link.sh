#!/bin/bash
# One link of the training chain on the device machine (a GPU; issue 15, point 5): unpack make gpu-pack's folder,
# generate the campaign's train / val data there (no registry is reachable from it), fine-tune from the pack's
# checkpoint for GPU_MINUTES, export, and leave under $OUT the 8 files training.gpu_pack import turns into a run.
#
#   here:        make gpu-pack                      (writes gpu_pack/, checks it fits the 64 MiB that travel)
#   on the GPU:  bash training/gpu_link.sh          (device tool, carry ["gpu_pack"], timeout_s 590)
#   here again:  make gpu-import GPU_RESULTS=<files_at>
#
# Sized for one 10-minute device command: data about 1-2 min on 16 cores (not measured yet), GPU_MINUTES of
# training (default 5), export and copies under 1 min. A dry run on this CPU (small data, seconds of training), in
# a scratch clone: the script unpacks the pack's train-split mesh table over ./data/meshes:
#   OUT=/tmp/gpu_dry GPU_DEVICE=cpu GPU_MINUTES=0.2 GPU_GENERATE_EXTRA="--train 24 --val 8 --real-views 1
#   --real-val-views 1" GPU_TRAIN_EXTRA="--workers 0 --batch-size 4 --val-samples 8" bash training/gpu_link.sh
set -euo pipefail
PACK=${GPU_PACK:-gpu_pack}
RESULTS=${OUT:-runs/gpu_out}
MINUTES=${GPU_MINUTES:-5}
DEVICE=${GPU_DEVICE:-cuda}
WORKERS=${GPU_WORKERS:-$(nproc)}
PY=${PY:-python3}
DATA=${GPU_DATA:-data/synthetic/gpu_dense}
RUN=${GPU_RUN:-runs/gpu_link}
export PYTHONUNBUFFERED=1
mkdir -p "$RESULTS"
exec > >(tee "$RESULTS/log.txt") 2>&1
t0=$(date +%s)
stamp() { echo "[$(($(date +%s) - t0)) s] $*"; }

test -f "$PACK/pack.json" || { echo "error: no $PACK/pack.json: run make gpu-pack here and carry $PACK"; exit 2; }
stamp "machine: $(nproc) cores, $(uname -m); $(nvidia-smi -L 2>/dev/null || echo 'no nvidia-smi')"
$PY -c 'import torch, numpy, cv2; print("torch", torch.__version__, "cuda", torch.cuda.is_available(),
    "numpy", numpy.__version__, "opencv", cv2.__version__)'

mkdir -p data/meshes
tar xzf "$PACK/meshes.tar.gz" -C data/meshes
stamp "meshes unpacked: $(wc -l < data/meshes/models.jsonl) train-split models"

# shellcheck disable=SC2046  # the flag files hold space-separated flags
$PY -m training.synthetic.generate --out "$DATA" $(cat "$PACK/generate_flags.txt") --test 0 --novel 0 \
    --workers "$WORKERS" --quiet ${GPU_GENERATE_EXTRA:-}
stamp "data: $(wc -l < "$DATA/train.jsonl") train / $(wc -l < "$DATA/val.jsonl") val records"
# the same records as this chain's data here? (numpy or OpenCV builds may round differently: reported, not fatal)
$PY - "$PACK/pack.json" "$DATA" <<'EOF'
import hashlib, json, sys
expected = json.load(open(sys.argv[1]))["records_sha256"]
for split, digest in expected.items():
    got = hashlib.sha256(open(f"{sys.argv[2]}/{split}.jsonl", "rb").read()).hexdigest()
    print(f"{split}.jsonl: {'the same records as' if got == digest else 'records DIFFER from'} the pack's data")
EOF

# shellcheck disable=SC2046
$PY -m training.train --data "$DATA" --out "$RUN" $(cat "$PACK/train_flags.txt") --init-from "$PACK/init.pt" \
    --time-budget-minutes "$MINUTES" --device "$DEVICE" --seed 0 ${GPU_TRAIN_EXTRA:-}
stamp "trained"

$PY -m training.export --checkpoint "$RUN/last.pt" --out "$RESULTS/model.onnx"
$PY -m training.gpu_pack slim "$RUN/last.pt" "$RESULTS/last.pt"  # half the size: under the 16 MiB a file may be
for f in config.json summary.json train_log.csv val_log.csv data_manifest.json; do cp "$RUN/$f" "$RESULTS/$f"; done
stamp "done: $(ls "$RESULTS" | tr '\n' ' ')"
