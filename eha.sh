#!/usr/bin/env bash
# eha_control entry script: creates .venv on first use, then dispatches subcommands.
#   ./eha.sh run [--case 1|2|3|4|pi] [--duration S] [--record FILE.mcap] [--params FILE.yaml]
#                [--mode sim|can] [--lockstep|--realtime] [--can-interface I --can-channel C]
#   ./eha.sh test [pytest args]      run the whole test suite
#   ./eha.sh cases [--out DIR] [--rate HZ]   offline paper cases (no ROS graph)
#   ./eha.sh report BAG [--out DIR] | replay BAG [...] | bench [--json FILE] | rig [...]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
py="${EHA_PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3

ensure_venv() {
  local stamp="$venv/.eha-installed"
  if [ -f "$stamp" ] && cmp -s "$stamp" "$here/requirements.txt"; then return 0; fi
  echo "eha.sh: setting up $venv (first use; pinned dependencies from requirements.txt)" >&2
  [ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --upgrade pip setuptools wheel >&2
  "$venv/bin/python" -m pip install -q -r "$here/requirements.txt" >&2
  "$venv/bin/python" -m pip install -q --no-deps -e "$here" >&2
  cp "$here/requirements.txt" "$stamp"
}

ensure_venv
export PATH="$venv/bin:$PATH"
# DDS stays on loopback; each invocation picks its own domain unless the caller set one.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 101 ))}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"

cmd="${1:-run}"; [ $# -gt 0 ] && shift
case "$cmd" in
  test)   cd "$here" && exec "$venv/bin/python" -m pytest test "$@" ;;
  lint)   cd "$here" && exec "$venv/bin/ruff" check . ;;
  run|cases|report|replay|bench|rig)
          exec "$venv/bin/python" -m eha_control.cli "$cmd" "$@" ;;
  *) echo "eha.sh: unknown command '$cmd' (run|test|cases|report|replay|bench|rig|lint)" >&2; exit 2 ;;
esac
