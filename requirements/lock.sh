#!/usr/bin/env bash
# Regenerate the hash-locked requirements that the image and `make install` install (docs/deploy.md).
#   lock.txt       CPU image and `make install`: the project + extra ros2, torch's CPU build
#   lock-ray.txt   the Ray images (docker compose --profile ray): lock.txt + extra ray
#   lock-cuda.txt  the CUDA image: the project + extra ros2, PyPI's torch (the CUDA build)
# uv keeps the pins already in an output file; pass --upgrade (or --upgrade-package NAME) to move them.
# Extra arguments go to every `uv pip compile` (e.g. -c constraints.txt). Needs uv (pip install uv).
# The CPU wheel is looked up in TORCH_CPU_LINKS: pip's find-links where it is set (this machine keeps the
# wheel there), else the CPU index's torch page.
set -euo pipefail
cd "$(dirname "$0")/.."
UV=${UV:-uv}
LINKS=${TORCH_CPU_LINKS:-$(pip config get global.find-links 2>/dev/null || echo https://download.pytorch.org/whl/cpu/torch/)}
common=(--generate-hashes --python-version 3.11 --python-platform x86_64-manylinux_2_28
        --index-url https://pypi.org/simple --custom-compile-command "bash requirements/lock.sh" "$@")
"$UV" pip compile pyproject.toml requirements/cpu.in --extra ros2 --find-links "$LINKS" "${common[@]}" \
  -o requirements/lock.txt
"$UV" pip compile pyproject.toml requirements/cpu.in --extra ros2 --extra ray --find-links "$LINKS" \
  -c requirements/lock.txt "${common[@]}" -o requirements/lock-ray.txt
# the same versions as the CPU locks for everything but torch and what only the CUDA build brings
pins=$(mktemp); trap 'rm -f "$pins"' EXIT
grep -E '^[a-z0-9]' requirements/lock-ray.txt | grep -v '^torch==' | cut -d' ' -f1 >"$pins"
"$UV" pip compile pyproject.toml requirements/cuda.in --extra ros2 -c "$pins" "${common[@]}" \
  -o requirements/lock-cuda.txt
sed -i "s|-c $pins|-c requirements/lock-ray.txt (all but torch)|" requirements/lock-cuda.txt
