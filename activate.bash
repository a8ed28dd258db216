# Source me from bash, after `make build` (or `make demo` / `make test`, which build):
#
#     source activate.bash
#
# The shell the Makefile's targets run in, for the commands of the README:
#   - the virtual environment .venv is active (`python` = .venv/bin/python);
#   - .venv is the ROS underlay (on AMENT_PREFIX_PATH, as /opt/ros/jazzy is on a stock install) and
#     the colcon overlay install/setup.bash is sourced on top of it;
#   - the package's executables are on PATH: install/wm_monitor/lib/wm_monitor/, the folder where
#     `ros2 run wm_monitor <name>` finds them (colcon installs them there, not in bin/), so
#     `train`, `calibrate`, `evaluate_detectors`, ... run by name.
# Sourcing it again changes nothing.
_wm_root="$(builtin cd "$(dirname "${BASH_SOURCE[0]}")" > /dev/null && pwd)"
if [ ! -f "$_wm_root/install/setup.bash" ] || [ ! -x "$_wm_root/.venv/bin/python" ]; then
  echo "activate.bash: $_wm_root is not built yet: run \`make build\` there first" 1>&2
  unset _wm_root
  return 1 2> /dev/null || exit 1
fi
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$_wm_root/.venv:"*) ;;
  *) export AMENT_PREFIX_PATH="$_wm_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
source "$_wm_root/install/setup.bash"
source "$_wm_root/.venv/bin/activate"
case ":$PATH:" in
  *":$_wm_root/install/wm_monitor/lib/wm_monitor:"*) ;;
  *) export PATH="$_wm_root/install/wm_monitor/lib/wm_monitor:$PATH" ;;
esac
unset _wm_root
