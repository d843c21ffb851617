#!/usr/bin/env bash
# Here, before a device call: download into .whl/ the pinned wheels (requirements.lock) that
# scripts/device_check.sh needs and the device machine's image lacks or holds at another
# version. The image's own torch, numpy, safetensors, pyarrow, typer and rich are used as they
# are. The LIBERO stack (robosuite's wheel alone is 193 MB) exceeds the 64 MiB a call carries,
# so the device check runs without the simulator and says so in its JSON.
set -euo pipefail
cd "$(dirname "$0")/.."
PKGS="lerobot draccus mergedeep datasets multiprocess dill gymnasium farama-notifications av
      transformers tokenizers peft accelerate pytz"
LIMIT_MIB=58  # a call carries 64 MiB, the working tree (~2 MiB) included
mkdir -p .whl
rm -f .whl/*.whl
for p in $PKGS; do
  pin=$(grep -i "^$p==" requirements.lock) || { echo "device_wheels: $p is not pinned in requirements.lock" >&2; exit 1; }
  .venv/bin/python -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    --platform any -d .whl "$pin"
done
size=$(du -cb .whl/*.whl | tail -1 | cut -f1)
echo "device_wheels: $(ls .whl/*.whl | wc -l) wheels, $((size / 1048576)) MiB in .whl/ (carry it: carry=[\".whl\"])"
if [ "$size" -gt $((LIMIT_MIB * 1048576)) ]; then
  echo "device_wheels: over $LIMIT_MIB MiB, which leaves too little of a call's 64 MiB for the working tree" >&2
  exit 1
fi
