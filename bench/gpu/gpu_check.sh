#!/usr/bin/env bash
# The GPU check of the training and export paths: one script, under 8 minutes on one H100.
# Run it on a machine with a CUDA GPU after changing training or export code (networks, losses,
# the trainers, the GRU kernels, ONNX export): the CPU suite skips every CUDA path it covers.
#
#   bash bench/gpu/gpu_check.sh        # from the repository root; logs under $OUT or /tmp/facts-gpu-check
#
# 1. the CUDA tests (tests/test_cuda.py: unrolled and cudnn_off GRU penalties against the CPU
#    kernel, the fast layers on CUDA, a StarGAN with bf16 autocast, also with the penalty in
#    bf16) and the CPU fast-path tests (fast layers);
# 2. bench/bench_train.py --device cuda at batches 32, 256 and 1024 (paper configuration: hidden
#    256, T 30, n_critic 5, viseme loss, bf16 autocast, unrolled GRU in the penalty), then
#    the lazy penalty (gan.gp_every=4) at 1024 and the bf16 penalty (gan.gp_precision=amp) at
#    32 and 1024;
# 3. bench/gpu/gpu_export_parity.py: a paper-size generator exported to ONNX, run in PyTorch on
#    CUDA, on the CPU and in onnxruntime (CUDA execution provider when present);
# and prints one table. Works with the repository installed (pip install -e .) or not: without
# it, the checkout is put on PYTHONPATH as the package `facts`. Each stage has its own timeout
# (150 + 150 + 45 + 75 + 50 s), so a hung stage shows as a failed row, not a hung script.
set -uo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-python3}
LOG=${OUT:-/tmp/facts-gpu-check}
mkdir -p "$LOG"
export FACTS_NO_PROGRESS=1 PYTHONUNBUFFERED=1
if ! "$PY" -c "import facts.train" 2>/dev/null; then
    mkdir -p /tmp/facts-gpu-path && ln -sfn "$PWD" /tmp/facts-gpu-path/facts
    export PYTHONPATH=/tmp/facts-gpu-path${PYTHONPATH:+:$PYTHONPATH}
fi
start=$(date +%s)
"$PY" -c "import torch, facts.train; assert torch.cuda.is_available(), 'no CUDA device'; \
print('torch', torch.__version__, torch.cuda.get_device_name(0))" 2>&1 | tee "$LOG/env.log" || exit 1

timeout 150 "$PY" -m pytest -q -p no:cacheprovider tests/test_cuda.py tests/test_train_speed.py \
    tests/test_train_networks.py 2>&1 | tee "$LOG/tests.log"
timeout 150 "$PY" bench/bench_train.py --device cuda --threads 4 --batches 32 256 1024 --steps 20 2>&1 \
    | tee "$LOG/bench_paper.log"
timeout 45 "$PY" bench/bench_train.py --device cuda --threads 4 --batches 1024 --steps 20 \
    --set gan.gp_every=4 2>&1 | tee "$LOG/bench_lazy.log"
timeout 75 "$PY" bench/bench_train.py --device cuda --threads 4 --batches 32 1024 --steps 20 \
    --set gan.gp_precision=amp 2>&1 | tee "$LOG/bench_amp.log"
timeout 50 "$PY" bench/gpu/gpu_export_parity.py --device cuda 2>&1 | tee "$LOG/parity.log"

"$PY" - "$LOG" "$(( $(date +%s) - start ))" <<'EOF'
import re, sys
from pathlib import Path

log, seconds = Path(sys.argv[1]), sys.argv[2]
def text(name):
    p = log / name
    return p.read_text(errors="replace") if p.exists() else ""
rows = [("device", text("env.log").strip().splitlines()[-1] if text("env.log").strip() else "?")]
m = re.findall(r"(\d+ (?:passed|failed|skipped|error)\w*)", text("tests.log"))
rows.append(("CUDA + fast-path tests", ", ".join(m) if m else "did not finish (see tests.log)"))
for name, what in (("bench_paper.log", "paper"), ("bench_lazy.log", "gp_every=4"),
                   ("bench_amp.log", "gp_precision=amp")):
    found = re.findall(r"^\s*(\d+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s*$", text(name), re.M)
    for b, rate, windows, _ in found:
        rows.append((f"train step, {what}, batch {b}", f"{float(rate):.1f} D steps/s, {float(windows):.0f} windows/s"))
    if not found:
        rows.append((f"train step, {what}", "did not finish (see " + name + ")"))
    for mode, ms in re.findall(r"^\s+(unrolled|cudnn_off)\s+([\d.]+) ms", text(name), re.M):
        rows.append((f"penalty pass batch 32, {mode} ({what} run)", f"{ms} ms"))
p = re.search(r"PARITY (.*)", text("parity.log"))
rows.append(("export parity", p.group(1) if p else "did not finish (see parity.log)"))
rows.append(("paper schedule, 10.8 M windows", "see windows/s above: >= 18000 windows/s meets 10 minutes"))
rows.append(("wall time of this check", f"{seconds} s"))
width = max(len(k) for k, _ in rows)
print("\n| check" + " " * (width - 5) + " | result |\n|" + "-" * (width + 2) + "|--------|")
for k, v in rows:
    print(f"| {k:{width}s} | {v} |")
EOF
