#!/usr/bin/env bash
# `make demo`: run `hil sim` on the embedded default config. While a part is not built yet,
# run the most complete chain that exists and say so.
set -uo pipefail
cd "$(dirname "$0")/.."
HIL=.venv/bin/hil
$HIL sim "$@"
rc=$?
[ $rc -ne 3 ] && exit $rc
echo
echo "make demo: \`hil sim\` is not built yet; showing what exists instead:" >&2
set -e
echo "== hil config check configs/ma_hori_stable.yaml (the embedded default)"
$HIL config check configs/ma_hori_stable.yaml
for cmd in "model info configs/ma_hori_stable.yaml" \
           "design fopi --plant-gain 194 --plant-tau 0.06025 --wgc 3 --alpha 0.95 --k 0.95 --approx crone1" \
           "design cdm --jm 0.0007 --jg 0.0034 --jl 0.0029 --ks 198.49"; do
    echo
    echo "== hil $cmd"
    $HIL $cmd || echo "(not available yet)"
done
