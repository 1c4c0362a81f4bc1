#!/bin/bash
# Checks examples/k8s/ as far as it can be checked without a cluster:
#  1. every YAML file against the Kubernetes API's JSON schemas, strictly
#     (unknown fields refused), for the oldest and newest versions that
#     kubernetes-validate (PyPI) carries: 1.25 and 1.37;
#  2. check.py: the Jobs agree with each other (completions, --shard N, the
#     merge's parts, the volume claim), then their containers' commands run
#     here as written, one per JOB_COMPLETION_INDEX, and the merged table
#     is compared with the unsharded sweep byte for byte.
#   examples/k8s/check.sh
# QUADAPT_BIN: the binary (default: cargo build --release). The validator
# goes into a venv, target/k8s-venv (QUADAPT_K8S_VENV).
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
venv="${QUADAPT_K8S_VENV:-$root/target/k8s-venv}"
if [ ! -x "$venv/bin/kubernetes-validate" ]; then
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check kubernetes-validate==1.37.0
fi
for v in 1.25 1.37; do
  "$venv/bin/kubernetes-validate" --strict -k "$v" examples/k8s/*.yaml
done
if [ -z "${QUADAPT_BIN:-}" ]; then
  cargo build --release --bin quadapt
  QUADAPT_BIN="$root/target/release/quadapt"
fi
"$venv/bin/python" examples/k8s/check.py "$QUADAPT_BIN"
