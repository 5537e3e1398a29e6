#!/usr/bin/env bash
# Validates the deploy files (deploy/check.py): their YAML, and that they agree with each other
# and with vcp. Installs PyYAML in a virtual environment of its own on first use; needs python3
# (with venv) and pip's access to PyPI, nothing else. A few seconds once the environment exists.
#   deploy/check.sh                      # with target/debug/vcp if built: its flags are checked too
#   VCP=target/release/vcp deploy/check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
source bench/venv.sh
venv="${DEPLOY_VENV:-$HOME/.cache/vcp-deploy/venv}"
bench_venv "$venv" yaml pyyaml
vcp=${VCP:-target/debug/vcp}
if [ -x "$vcp" ]; then
  "$venv/bin/python" deploy/check.py "$vcp"
else
  echo "no vcp binary at $vcp (build it, or set VCP=...): the deploy files' flags are not checked" >&2
  "$venv/bin/python" deploy/check.py
fi
