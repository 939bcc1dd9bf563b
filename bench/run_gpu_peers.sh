#!/bin/bash
# One call on the GPU machine for the GPU peers (issue: ct4d bench beside the peers):
# ct4d's bench_recon_gpu and ASTRA Toolbox's FDK_CUDA (bench/astra_peer.py) on the same
# card, the same geometry and sizes. ASTRA comes as its PyPI wheel with a CUDA 12
# runtime and a cuFFT shim, prepared here by ../shared/tools/astra-gpu/prepare.sh into
# .astra/ and carried in the call (`carry: [".astra"]`). Logs go to $OUT.
#   BUDGET=560 bash bench/run_gpu_peers.sh
set -o pipefail
BUDGET=${BUDGET:-560}
source bench/gpu_common.sh
status=0
if [ -f .astra/astra.whl ]; then
  rm -rf /tmp/astra_site && mkdir -p /tmp/astra_site && (cd /tmp/astra_site && python3 -m zipfile -e "$OLDPWD/.astra/astra.whl" .)
  export NCCL_NVLS_ENABLE=0
  PYTHONPATH=/tmp/astra_site LD_LIBRARY_PATH="$PWD/.astra/lib:/usr/local/cuda/lib64:${LD_LIBRARY_PATH:-}" PYTHONUNBUFFERED=1 \
    timeout $((BUDGET / 2)) python3 bench/astra_peer.py 3 > "$OUT/astra.log" 2>&1
  echo "astra_peer: exit $? after $SECONDS s" >> "$S"
else
  echo "| ASTRA FDK_CUDA | not run: .astra/astra.whl was not carried (prepare.sh) |" > "$OUT/astra.log"
fi
cat "$OUT/astra.log"
BUILD_LIMIT=$((BUDGET - SECONDS - 60)) core_build bench_recon_gpu
BG=$(find $B -name bench_recon_gpu -type f | head -1)
timeout $((BUDGET - SECONDS - 5)) "$BG" 3 > "$OUT/bench_recon.log" 2>&1 || status=2
echo "bench_recon_gpu: exit $status after $SECONDS s" >> "$S"
cat "$OUT/bench_recon.log"
cat "$S"
exit $status
