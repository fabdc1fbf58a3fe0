#!/usr/bin/env bash
# eha_control entry script: creates .venv on first use, then dispatches subcommands.
#   ./eha.sh run [--case 1|2|3|4|pi] [--duration S] [--record FILE.mcap] [--params FILE.yaml]
#                [--mode sim|can] [--lockstep|--realtime] [--can-interface I --can-channel C]
#   ./eha.sh test [--timing] [pytest args]   the test suite (timing measurements only with --timing)
#   ./eha.sh cases [--out DIR] [--rate HZ]   offline paper cases (no ROS graph)
#   ./eha.sh report BAG [--out DIR] | replay BAG [...] | bench [--json FILE] | rig [...]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
py="${EHA_PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3

ensure_venv() {
  local stamp="$venv/.eha-installed"  # what was installed: requirements.txt and setup.py (its executables)
  if [ -f "$stamp" ] && cat "$here/requirements.txt" "$here/setup.py" | cmp -s "$stamp" -; then return 0; fi
  echo "eha.sh: setting up $venv (first use; pinned dependencies from requirements.txt)" >&2
  [ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install -q pip==26.3.1 setuptools==79.0.1 wheel==0.48.0 >&2  # pinned; colcon-core needs setuptools < 80
  "$venv/bin/python" -m pip install -q -r "$here/requirements.txt" >&2
  "$venv/bin/python" -m pip install -q --no-deps -e "$here" >&2
  cat "$here/requirements.txt" "$here/setup.py" > "$stamp"
}

ensure_venv
export PATH="$venv/bin:$PATH"
# DDS stays on loopback; each invocation picks its own domain unless the caller set one.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export EHA_DOMAIN_GIVEN="${ROS_DOMAIN_ID:+1}"  # param, topic and live otherwise find a running graph's domain
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 101 ))}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"

usage() {
  cat <<'EOF'
usage: ./eha.sh COMMAND [options]     (every command answers --help)

  run       start the node graph: plant (or CAN bridge), DOB, controller, reference, recorder
            [--case 1|2|3|4|pi] [--duration S] [--record FILE.mcap] [--params FILE.yaml]
            [--mode sim|can] [--lockstep|--realtime] [--can-interface I --can-channel C] [--with-emulator]
            [--compose] [--live [--live-port P]] [--log-level L]
  cases     the paper's cases offline (no ROS graph): bags, metrics, figures
  report    figures, loop timing and metrics of a recorded bag
  replay    play a bag on the ROS graph, or --rerun the DOB and controller over it
  bench     loop timing, latency and cost against same-run baselines
  robustness  the offline closed loop over plant-vs-model variants (config/robustness.yaml), or
            --samples N --seed S: Monte Carlo plants (config/robustness_mc.yaml) on Dask or --executor processes
  tune      the design's free parameters by Optuna over Monte Carlo plants: [--objective p95|max]
            [--trials N] [--samples M] [--out OVERLAY.yaml] [--storage sqlite:///FILE.db]
  identify    fit the model (7) and the load (6) to a bag: estimates with intervals, a model overlay
  rig       the rig emulator on a CAN bus
  live      serve a running graph (or a replay) to Foxglove: [--port 8765] [--host 127.0.0.1]
  param     a running node's parameters: list|get|set|dump|load NODE [NAME [VALUE] | FILE]
  topic     the running graph's topics: list | hz TOPIC | echo TOPIC [--count N]
  test      the test suite (timing measurements left out; --timing runs only them)
  lint      ruff over the project, then mypy over eha_control and eha_sim
  help      this text
EOF
}

cmd="${1:-run}"; [ $# -gt 0 ] && shift
case "$cmd" in
  help|-h|--help) usage; exit 0 ;;
  test)   cd "$here" && exec "$venv/bin/python" -m pytest -n "${EHA_TEST_JOBS:-auto}" --dist loadgroup "$@" ;;
  lint)   cd "$here" && "$venv/bin/ruff" check . "$@" && exec "$venv/bin/mypy" ;;  # mypy: pyproject.toml [tool.mypy]
  run|cases|report|replay|bench|rig|robustness|tune|identify|live|param|topic)
          exec "$venv/bin/python" -m eha_control.tools.cli "$cmd" "$@" ;;
  *) echo "eha.sh: unknown command '$cmd' (commands: run cases report replay bench robustness tune identify rig live param topic test lint help)" >&2; exit 2 ;;
esac
