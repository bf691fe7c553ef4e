#!/usr/bin/env bash
# Install (scripts/setup.sh) and run the main job: `spnav demo` on the embedded simulator.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 JAX_PLATFORMS=${JAX_PLATFORMS:-cpu}
spnav demo "$@"
