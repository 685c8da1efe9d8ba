# Sourced by demo.sh and test.sh: creates or reuses the virtual environment with the ROS 2
# Jazzy wheels, installs this package into it, and confines ROS 2 to this host.
# Variables honoured: CMDF_VENV (default <repo>/.venv), PYTHON (default python3).
set -eu
CMDF_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
CMDF_VENV=${CMDF_VENV:-$CMDF_ROOT/.venv}
PYTHON=${PYTHON:-python3}
stamp="$CMDF_VENV/.cmdf_requirements.sha256"
want=$(sha256sum "$CMDF_ROOT/requirements.txt" | cut -d' ' -f1)
if [ ! -x "$CMDF_VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ] \
    || ! "$CMDF_VENV/bin/python" -c 'import rclpy, numpy, scipy, yaml' 2>/dev/null; then
  echo "cmdf_ros: setting up the virtual environment in $CMDF_VENV (about a minute)" >&2
  "$PYTHON" -m venv "$CMDF_VENV"
  "$CMDF_VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip
  "$CMDF_VENV/bin/python" -m pip install -q --disable-pip-version-check \
      -r "$CMDF_ROOT/requirements.txt"
  echo "$want" > "$stamp"
fi
# A real (non-editable) install, so that <venv>/lib/cmdf_ros and share/ look as after colcon.
"$CMDF_VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps \
    --force-reinstall "$CMDF_ROOT" >/dev/null
rm -rf "$CMDF_ROOT/build" "$CMDF_ROOT"/*.egg-info
export PATH="$CMDF_VENV/bin:$PATH"
# The wheels do not set this; ament_index_python (ros2 run's lookup) needs it.
export AMENT_PREFIX_PATH="$CMDF_VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
# DDS discovery never leaves this host; logs go to a folder of ours, not ~/.ros.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_LOG_DIR=${ROS_LOG_DIR:-$CMDF_ROOT/log/ros}
mkdir -p "$ROS_LOG_DIR"
# The matrices here are tiny: a threaded BLAS only adds contention (11 ms instead of 19 us
# per small solve was measured under load), all the more with one process per sensor.
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
