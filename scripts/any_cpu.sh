#!/usr/bin/env bash
# The bags replay bit for bit under every installed Python: test/any_cpu_child.py (the
# replay of every scenario bag against its recorded estimates, the controller's law
# against its recorded commands) once per interpreter.
#
#   scripts/any_cpu.sh                      # every Python of pyenv (3.10 and up)
#   scripts/any_cpu.sh python3.12 /usr/bin/python3.13 ...
#
# Each interpreter gets its own environment, .venv-any-cpu/<version>/ (kept, so a second
# run costs seconds): the libraries the replay needs (requirements.txt without the ROS
# wheels, which the replay does not import, and pytest) and the package, editable. The
# CPU variations (OpenBLAS kernels, numpy's SIMD targets, numba) are
# test/test_any_cpu.py's, in the suite; this is not, as a new environment per Python
# takes minutes. Exit code: 0 when every Python reproduced every bag.
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root" || exit 2
pythons=("$@")
if [[ ${#pythons[@]} -eq 0 ]]; then
    for p in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.*/bin/python3; do
        [[ -x "$p" ]] && pythons+=("$p")
    done
fi
if [[ ${#pythons[@]} -eq 0 ]]; then
    echo 'any_cpu: no Python found; name some: scripts/any_cpu.sh python3.12 ...' >&2
    exit 2
fi
# the replay's libraries: requirements.txt less the ROS wheels (ros-*), and pytest
mapfile -t needs < <(grep -v '^\s*#' requirements.txt | grep -v '^\s*$' | grep -v '^ros-')
needs+=(pytest)
failed=0
for python in "${pythons[@]}"; do
    version="$("$python" -c 'import sys; print("%d.%d.%d" % sys.version_info[:3])')" || {
        echo "any_cpu: $python does not run" >&2; failed=1; continue; }
    venv="$root/.venv-any-cpu/$version"
    if [[ ! -x "$venv/bin/python" ]] || ! "$venv/bin/python" -c 'import joint_observer, numba, pytest' 2>/dev/null; then
        echo "[any_cpu] $version: building $venv ..."
        "$python" -m venv "$venv" &&
            "$venv/bin/python" -m pip install --quiet "${needs[@]}" &&
            "$venv/bin/python" -m pip install --quiet --no-deps -e . || {
            echo "[any_cpu] $version: the environment does not install: skipped, FAILED" >&2
            failed=1; continue; }
    fi
    echo "[any_cpu] $version: replaying bags/ ..."
    if "$venv/bin/python" test/any_cpu_child.py; then
        echo "[any_cpu] $version: every bag bit for bit"
    else
        echo "[any_cpu] $version: FAILED" >&2
        failed=1
    fi
done
exit "$failed"
