#!/usr/bin/env bash
# Runs tests/test_launchers.py with ray, hydra-ray-launcher and hydra-submitit-launcher installed, in a throwaway
# virtualenv on top of the current environment, so the ray and slurm launcher tests run instead of skipping.
# The current environment is left untouched: hydra-ray-launcher pins cloudpickle<3, which would otherwise
# downgrade cloudpickle and joblib there. Usage: scripts/test_launchers_with_ray.sh [VENV_DIR] [pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."

venv="${1:-$(mktemp -d)/venv}"
shift || true
if [ ! -x "$venv/bin/python" ]; then
  python -m venv --system-site-packages "$venv"
  "$venv/bin/pip" install --quiet "ray[default]>=2.9" "hydra-ray-launcher>=1.2" "hydra-submitit-launcher>=1.2"
fi
"$venv/bin/python" -m pytest -q -rs tests/test_launchers.py "$@"
