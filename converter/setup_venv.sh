#!/usr/bin/env bash
# Make (or refresh) the project's Python environment in .venv at the repository root.
# Idempotent: a venv whose requirements stamp matches converter/requirements.txt is reused.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.venv"
req="$root/converter/requirements.txt"
stamp="$venv/.requirements.sha256"
want=$(sha256sum "$req" | cut -d' ' -f1)
if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
# torch from PyPI and its CUDA libraries take about 5.5 GB: on a fuller disk the downloads are cut
# short and pip reports them as interrupted connections, so say so first.
avail_kb=$(df -Pk "$root" | awk 'NR == 2 { print $4 }')
if [ -n "$avail_kb" ] && [ "$avail_kb" -lt $((7 * 1024 * 1024)) ]; then
  echo "setup_venv: warning: only $((avail_kb / 1024)) MiB free on $(df -P "$root" | awk 'NR == 2 { print $6 }'); the venv needs about 6 GiB" >&2
fi
python3 -m venv "$venv"
# The registry's connection sometimes drops in the middle of a large wheel (torch pulls in
# several hundred MB of them): each download is resumed up to 20 times, and the whole install
# is tried again, up to 4 times, keeping the wheels that did arrive in pip's cache.
with_retries() {
  local attempt
  for attempt in 1 2 3 4; do
    if "$@"; then
      return 0
    fi
    echo "setup_venv: attempt $attempt of 4 failed: $*" >&2
    sleep $((attempt * 10))
  done
  return 1
}
with_retries "$venv/bin/python" -m pip install --quiet --retries 10 --timeout 60 --upgrade pip==26.3.1
with_retries "$venv/bin/python" -m pip install --quiet --retries 10 --timeout 60 --resume-retries 20 -r "$req"
echo "$want" > "$stamp"
