#!/usr/bin/env bash
# The package as a ROS user runs it: colcon build, then the real `ros2` command line on every
# launch file and on the README's `ros2` commands, each checked; one PASS/FAIL line per check.
#
# usage: scripts/ros2_smoke.sh [WORK_DIR]       (KEEP=1 keeps WORK_DIR's logs on success)
#
# The `ros2` command line (ros2cli, launch, launch_ros: not on PyPI) comes from the harness
# that ../shared/tools/ros2cli/build.sh builds from public sources: ROS2CLI=DIR names one
# built already (DIR/venv/bin/ros2), else it is built into ~/.cache/ros2cli (about 4 minutes).
# ROS2CLI_TOOL=DIR names the tool's folder if it is not ../shared/tools/ros2cli or
# ../../shared/tools/ros2cli from the repository (a worktree). Not in CI: a user's clone has
# no ../shared.
#
# The package is copied (the files git tracks or would add) into WORK_DIR/ws/src and built
# there with colcon; its Python dependencies are pip-installed into the harness's venv from
# setup.py's install_requires (`pip install REPO`, then the package itself uninstalled, so
# the colcon build is the one found). Every ROS process runs on ROS_DOMAIN_ID (default: a
# random one in 102..201) with discovery on localhost only, under `timeout`, and is stopped
# by its own process group.
set -u
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
TOOL=${ROS2CLI_TOOL:-}
if [ -z "$TOOL" ]; then
  for c in "$REPO/../shared/tools/ros2cli" "$REPO/../../shared/tools/ros2cli"; do
    [ -x "$c/build.sh" ] && TOOL=$(cd "$c" && pwd) && break
  done
fi
if [ -z "$TOOL" ] || [ ! -f "$TOOL/env.sh" ]; then
  echo "ros2_smoke: no ros2cli tool (../shared/tools/ros2cli); set ROS2CLI_TOOL=DIR" >&2
  exit 2
fi
HARNESS=${ROS2CLI:-${XDG_CACHE_HOME:-$HOME/.cache}/ros2cli}
if [ ! -x "$HARNESS/venv/bin/ros2" ]; then
  echo "ros2_smoke: building the ros2 harness into $HARNESS (about 4 minutes)"
  JOBS=${JOBS:-1} nice "$TOOL/build.sh" "$TOOL/ros2-jazzy-cli-sources.tar.gz" "$HARNESS" \
    || { echo "ros2_smoke: build.sh failed" >&2; exit 2; }
fi
GIVEN_WORK=${1:-}  # a WORK_DIR the user named is never deleted
WORK=${GIVEN_WORK:-$(mktemp -d "${TMPDIR:-/tmp}/jo-ros2-smoke.XXXXXX")}
mkdir -p "$WORK" && WORK=$(cd "$WORK" && pwd)
LOGS=$WORK/logs; mkdir -p "$LOGS"

export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( 102 + RANDOM % 100 ))}
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_LOG_DIR=$WORK/roslog PYTHONUNBUFFERED=1 RCUTILS_COLORIZED_OUTPUT=0
unset ROS_STATIC_PEERS ROS_LOCALHOST_ONLY
# shellcheck source=/dev/null
. "$TOOL/env.sh" "$HARNESS" || exit 2
PY=$HARNESS/venv/bin/python
echo "ros2_smoke: WORK=$WORK ROS_DOMAIN_ID=$ROS_DOMAIN_ID harness=$HARNESS"

PASS=0; FAIL=0; FAILED=(); BG=()
BG_TIMEOUT=${BG_TIMEOUT:-900}  # s: the most a background node may live (each is stopped sooner)
result() {  # NAME OK(0/1) LOGFILE [WHAT]: one line, the log's tail on a failure
  if [ "$2" -eq 0 ]; then PASS=$((PASS + 1)); echo "PASS  $1${4:+: $4}"
  else FAIL=$((FAIL + 1)); FAILED+=("$1"); echo "FAIL  $1"; sed 's/^/      | /' "$3" | tail -15; fi
}
logfile() { echo "$LOGS/$(echo "$1" | tr -c 'A-Za-z0-9_.-' '_').log"; }
# check NAME TIMEOUT REGEX CMD...: CMD's output must match REGEX (up to 3 tries: discovery on
# a loaded machine can miss a first one); prints the matching line
check() {
  local name=$1 t=$2 re=$3; shift 3
  local lf i ok; lf=$(logfile "$name")
  for i in 1 2 3; do
    timeout -k 5 "$t" "$@" > "$lf" 2>&1; echo "[rc=$? try $i] $*" >> "$lf"
    grep -Eq -- "$re" "$lf" && break
    sleep 1
  done
  grep -Eq -- "$re" "$lf"; ok=$?
  result "$name" "$ok" "$lf" "$(grep -Em1 -- "$re" "$lf" | tr -s ' ' | cut -c1-150)"
}
# refuse NAME TIMEOUT REGEX CMD...: CMD must fail and print REGEX
refuse() {
  local name=$1 t=$2 re=$3 lf rc; shift 3; lf=$(logfile "$name")
  timeout -k 5 "$t" "$@" > "$lf" 2>&1; rc=$?
  [ "$rc" -ne 0 ] && grep -Eq -- "$re" "$lf"
  result "$name" $? "$lf" "exit $rc, $(grep -Em1 -- "$re" "$lf" | cut -c1-120)"
}
# await WHAT TIMEOUT REGEX CMD...: run CMD every 2 s until it prints REGEX (a node coming up
# on a loaded machine: imports, the numba cache); says how long it took, or fails
await() {
  local what=$1 t=$2 re=$3 start=$SECONDS lf; shift 3; lf=$(logfile "await $what")
  while [ $((SECONDS - start)) -lt "$t" ]; do
    timeout -k 5 30 "$@" > "$lf" 2>&1
    if grep -Eq -- "$re" "$lf"; then echo "      up after $((SECONDS - start)) s: $what"; return 0; fi
    sleep 2
  done
  result "$what within $t s" 1 "$lf"
}
start_bg() {  # NAME TIMEOUT CMD... -> BGPID (timeout leads a process group of its own)
  local lf; lf=$(logfile "bg_$1"); shift
  local t=$1; shift
  timeout -k 25 "$t" "$@" > "$lf" 2>&1 &  # -k: ros2 launch's own teardown takes its time
  BGPID=$!; BG+=("$BGPID")
  echo "      started: $* (pid $BGPID)"
}
stop_bg() {  # PID: SIGINT to its process group, SIGKILL after 20 s; says which it took
  local pid=$1 i how=SIGINT
  kill -INT -- "-$pid" 2>/dev/null || kill -INT "$pid" 2>/dev/null
  for i in $(seq 40); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
  if kill -0 "$pid" 2>/dev/null; then how="SIGKILL after 20 s"; kill -KILL -- "-$pid" 2>/dev/null; fi
  { wait "$pid"; } 2>/dev/null
  echo "      stopped pid $pid ($how)"
  return 0
}
stop_all() { local p; for p in "${BG[@]}"; do kill -0 "$p" 2>/dev/null && stop_bg "$p"; done; BG=(); }
cleanup() {
  stop_all
  timeout -k 5 20 ros2 daemon stop > "$LOGS/daemon_stop.log" 2>&1
  if [ "${KEEP:-0}" = 1 ] || [ "$FAIL" -gt 0 ]; then echo "ros2_smoke: logs kept in $LOGS"
  elif [ -z "$GIVEN_WORK" ]; then rm -rf "$WORK"; fi
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# -------------------------------------------------------------- the package's dependencies
if ! "$PY" -c 'import numpy, scipy, yaml, matplotlib, numba, rosbags, mcap, mcap_ros2' 2>/dev/null
then
  echo "      pip install $REPO into the harness venv (setup.py install_requires), then uninstall it"
  "$PY" -m pip install -q "$REPO" > "$LOGS/pip.log" 2>&1 \
    && "$PY" -m pip uninstall -q -y joint_observer >> "$LOGS/pip.log" 2>&1
fi
check 'install_requires gives every import' 60 '^imports ok' \
  "$PY" -c 'import numpy, scipy, yaml, matplotlib, numba, rosbags, mcap, mcap_ros2; print("imports ok")'

# -------------------------------------------------------------- colcon workspace
WS=$WORK/ws; rm -rf "$WS"; mkdir -p "$WS/src/joint_observer"
(cd "$REPO" && git ls-files --cached --others --exclude-standard \
  | while IFS= read -r f; do [ -f "$f" ] && printf '%s\n' "$f"; done | tar -cf - -T -) \
  | tar -xf - -C "$WS/src/joint_observer"
check 'colcon build' 600 'Summary: 1 package finished' \
  bash -c "cd '$WS' && colcon build --packages-select joint_observer --event-handlers console_cohesion+"
# shellcheck source=/dev/null
. "$TOOL/env.sh" "$HARNESS" "$WS/install" || exit 2
SHARE=$WS/install/joint_observer/share/joint_observer
DEFAULT=$SHARE/config/default.yaml

check 'ros2 pkg executables' 30 'joint_observer velocity_filler' ros2 pkg executables joint_observer
for e in sim_joint observer controller loop joint-observer; do
  grep -q "joint_observer $e\$" "$(logfile 'ros2 pkg executables')" \
    || result "executable $e" 1 "$(logfile 'ros2 pkg executables')"
done
check 'ros2 run joint_observer joint-observer compile' 300 '.' \
  ros2 run joint_observer joint-observer compile
for f in observer velocity_filler demo; do
  check "ros2 launch $f.launch.py --show-args" 60 "'params_file'" \
    ros2 launch joint_observer "$f.launch.py" --show-args
done
for a in namespace joint_states joint_states_estimated use_sim_time controller effort_commands; do
  grep -q "'$a'" "$(logfile 'ros2 launch observer.launch.py --show-args')" \
    || result "observer.launch.py declares $a" 1 "$(logfile 'ros2 launch observer.launch.py --show-args')"
done
grep -q "'joint_states_filled'" "$(logfile 'ros2 launch velocity_filler.launch.py --show-args')" \
  || result 'velocity_filler.launch.py declares joint_states_filled' 1 \
       "$(logfile 'ros2 launch velocity_filler.launch.py --show-args')"

# -------------------------------------------------------------- demo.launch.py
echo "--- demo.launch.py (one process)"
start_bg demo $BG_TIMEOUT ros2 launch joint_observer demo.launch.py
await 'demo: /joint_states_estimated published' 240 '^/joint_states_estimated$' ros2 topic list
check 'demo: ros2 topic echo /joint_states_estimated --once' 40 '^velocity:' \
  ros2 topic echo /joint_states_estimated --once
check 'demo: ros2 topic hz /joint_states' 25 'average rate: [0-9]' \
  ros2 topic hz /joint_states --window 500
check 'demo: ros2 topic list' 20 '^/effort_commands_stamped$' ros2 topic list
check 'demo: ros2 param get /observer estimator (default.yaml: luenberger)' 20 \
  'String value is: luenberger' ros2 param get /observer estimator
check 'demo: ros2 param get /controller allow_multiple_estimators' 20 \
  'Boolean value is: False' ros2 param get /controller allow_multiple_estimators
# a second observer publishing joint_states_estimated: the controller must stop
start_bg second_observer $BG_TIMEOUT ros2 run joint_observer observer --ros-args --params-file "$DEFAULT" \
  -r __ns:=/second -r joint_states:=/joint_states -r joint_states_estimated:=/joint_states_estimated
await 'the second observer' 240 '^/second/observer$' ros2 node list
# 15 s of frame_ids (a loaded machine also sends the watchdog's 'stale' among them)
check 'demo + second observer: zero torque (frame_id)' 15 '^multiple_estimators$' \
  ros2 topic echo /effort_commands_stamped --field header.frame_id
check 'demo + second observer: ros2 topic info /joint_states_estimated' 30 'Publisher count: 2' \
  ros2 topic info /joint_states_estimated
check 'demo + second observer: /diagnostics ERROR names both' 30 'second/observer' \
  ros2 topic echo /diagnostics --once --filter \
  "'publishers of /joint_states_estimated' in m.status[0].name and m.status[0].level == b'\\x02'"
stop_bg "$BGPID"
check 'demo, second observer stopped: torque from the law again' 15 '^ok$' \
  ros2 topic echo /effort_commands_stamped --field header.frame_id
stop_all

echo "--- demo.launch.py one_process:=false"
start_bg demo_separate $BG_TIMEOUT ros2 launch joint_observer demo.launch.py one_process:=false
await 'demo separate: /controller' 240 '^/controller$' ros2 node list
check 'demo separate: ros2 node list' 30 '^/controller$' ros2 node list
check 'demo separate: ros2 topic echo /effort_commands --once' 40 '^data:' \
  ros2 topic echo /effort_commands --once
stop_all

# -------------------------------------------------------------- on a robot (ros2_control)
echo "--- the README's ros2_control case: a driver on /joint_states, /effort_controller/commands"
# the driver: sim_joint publishing /joint_states, taking the effort forward-command topic
start_bg driver $BG_TIMEOUT ros2 run joint_observer sim_joint --ros-args --params-file "$DEFAULT" \
  -r effort_commands:=/effort_controller/commands
start_bg robot $BG_TIMEOUT ros2 launch joint_observer observer.launch.py params_file:="$DEFAULT" \
  namespace:=arm joint_states:=/joint_states controller:=true \
  effort_commands:=/effort_controller/commands
await 'robot: /arm/controller' 240 '^/arm/controller$' ros2 node list
check 'robot: ros2 topic echo /arm/joint_states_estimated --once' 40 '^velocity:' \
  ros2 topic echo /arm/joint_states_estimated --once
check 'robot: ros2 topic echo /effort_controller/commands --once' 40 '^data:' \
  ros2 topic echo /effort_controller/commands --once
check 'robot: ros2 param get /arm/observer estimator (the params file: luenberger)' 20 \
  'String value is: luenberger' ros2 param get /arm/observer estimator
check 'robot: ros2 param get /arm/controller joints' 20 "joint1" \
  ros2 param get /arm/controller joints
check 'robot: ros2 param get /arm/observer use_sim_time' 20 'Boolean value is: False' \
  ros2 param get /arm/observer use_sim_time
check 'robot: ros2 param list /arm/controller' 20 'feedback_gain' ros2 param list /arm/controller
stop_bg "$BGPID"
# the README's ros2 run of the observer on the same driver
start_bg run_observer $BG_TIMEOUT ros2 run joint_observer observer --ros-args --params-file "$DEFAULT" \
  -r joint_states:=/joint_states -r __ns:=/arm
await 'ros2 run observer in /arm' 240 '^/arm/observer$' ros2 node list
check 'ros2 run observer -r __ns:=/arm: /arm/joint_states_estimated' 40 '^velocity:' \
  ros2 topic echo /arm/joint_states_estimated --once
stop_bg "$BGPID"
# use_sim_time:=true: the parameter is set (no /clock: no estimate is expected)
start_bg sim_time $BG_TIMEOUT ros2 launch joint_observer observer.launch.py use_sim_time:=true \
  namespace:=simtime
await 'the observer in /simtime' 240 '^/simtime/observer$' ros2 node list
check 'observer.launch.py use_sim_time:=true' 30 'Boolean value is: True' \
  ros2 param get /simtime/observer use_sim_time
stop_bg "$BGPID"

echo "--- velocity_filler.launch.py"
cat > "$WORK/filler.yaml" <<'EOF'
/**/velocity_filler:
  ros__parameters:
    rate: 1000.0
    keep_reported_velocity: true
    encoder_noise: [0.002]
EOF
start_bg filler $BG_TIMEOUT ros2 launch joint_observer velocity_filler.launch.py \
  params_file:="$WORK/filler.yaml" joint_states:=/joint_states joint_states_filled:=/joint_states_filled
await 'the velocity filler' 240 '^/velocity_filler$' ros2 node list
check 'filler: ros2 topic echo /joint_states_filled --once' 40 '^velocity:' \
  ros2 topic echo /joint_states_filled --once
check 'filler: ros2 param get /velocity_filler keep_reported_velocity (the file: true)' 20 \
  'Boolean value is: True' ros2 param get /velocity_filler keep_reported_velocity
check 'filler: ros2 param get /velocity_filler encoder_noise (the file: [0.002])' 20 \
  '0\.002' ros2 param get /velocity_filler encoder_noise
stop_all

# -------------------------------------------------------------- what is not there
refuse 'ros2 security is absent (no sros2 in these wheels)' 30 "invalid choice: 'security'" \
  ros2 security --help
check 'ros2 bag is absent (rosbag2 is C++): joint-observer play/record instead' 30 \
  "invalid choice" bash -c 'ros2 bag --help 2>&1; true'

echo "ros2_smoke: $PASS passed, $FAIL failed${FAILED[*]:+: ${FAILED[*]}}"
[ "$FAIL" -eq 0 ]
