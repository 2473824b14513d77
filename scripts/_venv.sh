# shellcheck shell=bash
# Sourced, not run: `. scripts/_venv.sh --runtime` or `. scripts/_venv.sh --test`.
# (Always pass one: sourced with no arguments, bash hands it the caller's own "$@".)
#
# Makes <repo>/.venv ready and activates it in the calling shell:
#   - creates it, if missing or broken, with the first of $JOINT_OBSERVER_PYTHON,
#     python3.12, python3.11, python3 that actually runs and is >= 3.10;
#   - installs requirements.txt (+ requirements-test.txt with --test) and the package
#     itself, editable, at the exact versions of requirements-lock.txt (pip's constraints,
#     `-c`; pip itself too), only when those files (or setup.py / setup.cfg / the
#     interpreter) changed since the last install: a hash of them is kept in
#     .venv/.stamp-*, so the second run costs well under a second, and a new lock
#     reinstalls. scripts/lock.sh writes the lock; a checkout without one installs the
#     newest versions pip finds;
#   - exports ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID.
#
# Editable (`pip install -e .`): the tests and the demo then always run the working
# tree; a regular install would go stale whenever a .py file changed without any of the
# stamped files changing. The ROS-workspace install (data files under share/) is covered
# separately by test/test_packaging.py with colcon.
#
# ROS_DOMAIN_ID: DDS traffic is machine-wide, so each run gets its own domain unless the
# caller set one. The candidate starts at (pid % 101) + 1, i.e. in 1..101 (0 is everyone's
# default; 101 is the top of the range every RMW maps to valid ports), and with flock(1)
# available the run claims it by holding /tmp/joint_observer-ros-domain-<id>.lock open:
# a domain another joint_observer run holds is skipped. The lock lives exactly as long as
# the process this shell exec's into (pytest, the demo), and the kernel drops it when
# that process ends, however it ends.

_jo_log() { printf '[venv] %s\n' "$*" >&2; }

_jo_pick_python() {
    local candidate
    for candidate in ${JOINT_OBSERVER_PYTHON:-} python3.12 python3.11 python3; do
        command -v "$candidate" >/dev/null 2>&1 || continue
        # A pyenv shim exists even when its version is not selected: run it to be sure.
        if "$candidate" -c 'import sys, venv, ensurepip
sys.exit(0 if sys.version_info >= (3, 10) else 1)' >/dev/null 2>&1; then
            printf '%s\n' "$candidate"
            return 0
        fi
    done
    return 1
}

_jo_hash() {  # hash of the interpreter version and the given files (missing ones count)
    "$JO_ROOT/.venv/bin/python" - "$@" <<'PY'
import hashlib
import sys
from pathlib import Path

digest = hashlib.sha256(sys.version.encode())
for name in sys.argv[1:]:
    path = Path(name)
    digest.update(name.encode())
    digest.update(path.read_bytes() if path.is_file() else b'<missing>')
print(digest.hexdigest())
PY
}

_jo_claim_domain() {
    if [[ -n "${ROS_DOMAIN_ID:-}" ]]; then
        return 0
    fi
    local start=$(( $$ % 101 + 1 )) offset domain
    if command -v flock >/dev/null 2>&1; then
        for (( offset = 0; offset < 101; offset++ )); do
            domain=$(( (start - 1 + offset) % 101 + 1 ))
            exec {JO_DOMAIN_FD}>>"/tmp/joint_observer-ros-domain-${domain}.lock" || continue
            if flock -n "$JO_DOMAIN_FD"; then
                export ROS_DOMAIN_ID=$domain
                return 0
            fi
            exec {JO_DOMAIN_FD}>&-
        done
        _jo_log "all 101 domain locks are held; using $start unlocked"
    fi
    export ROS_DOMAIN_ID=$start
}

_jo_venv_main() {
    local with_test=0 arg
    for arg in "$@"; do
        case "$arg" in
            --runtime) with_test=0 ;;
            --test) with_test=1 ;;
            *) _jo_log "unknown option $arg (expected --runtime or --test)"; return 2 ;;
        esac
    done

    JO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    export JO_ROOT
    local venv="$JO_ROOT/.venv" started=$SECONDS

    # One installer at a time per checkout (parallel test runs share .venv).
    local lock_fd=''
    if command -v flock >/dev/null 2>&1; then
        local key
        key=$(printf '%s' "$JO_ROOT" | cksum | cut -d' ' -f1)
        exec {lock_fd}>>"/tmp/joint_observer-venv-${key}.lock"
        flock "$lock_fd"
    fi

    if [[ -x "$venv/bin/python" ]] && ! "$venv/bin/python" -c 'import sys' >/dev/null 2>&1; then
        _jo_log "$venv is broken (its interpreter does not start); recreating it"
        rm -rf "$venv"
    fi
    if [[ ! -x "$venv/bin/python" ]]; then
        local python
        if ! python=$(_jo_pick_python); then
            _jo_log 'no usable Python >= 3.10 with venv/ensurepip found'
            _jo_log '(tried $JOINT_OBSERVER_PYTHON, python3.12, python3.11, python3;'
            _jo_log ' on Debian/Ubuntu: apt-get install python3-venv)'
            return 1
        fi
        _jo_log "creating $venv with $("$python" -c 'import sys; print(sys.executable, sys.version.split()[0])')"
        "$python" -m venv "$venv" || return 1
    fi
    local -a constraints=()
    [[ -f "$JO_ROOT/requirements-lock.txt" ]] && constraints=(-c requirements-lock.txt)

    # Stamps: .stamp-runtime covers requirements.txt + the package, .stamp-test adds
    # requirements-test.txt. Each holds the hash of what was installed.
    local -a runtime_files=(requirements.txt requirements-lock.txt setup.py setup.cfg)
    local -a pip_args=(${constraints[@]+"${constraints[@]}"} -r requirements.txt)
    local -a stamps=(runtime)
    local want_runtime want_test='' stale=0 name want
    want_runtime=$(cd "$JO_ROOT" && _jo_hash "${runtime_files[@]}")
    if (( with_test )); then
        pip_args+=(-r requirements-test.txt)
        stamps+=(test)
        want_test=$(cd "$JO_ROOT" && _jo_hash "${runtime_files[@]}" requirements-test.txt)
    fi
    for name in "${stamps[@]}"; do
        want=$want_runtime
        [[ "$name" == test ]] && want=$want_test
        [[ "$(cat "$venv/.stamp-$name" 2>/dev/null)" == "$want" ]] || stale=1
    done
    if (( stale )); then
        _jo_log "installing ${stamps[*]} requirements and joint_observer (editable) ..."
        if ! (cd "$JO_ROOT" &&
              "$venv/bin/python" -m pip install --quiet \
                  ${constraints[@]+"${constraints[@]}"} --upgrade pip &&
              "$venv/bin/python" -m pip install --quiet "${pip_args[@]}" -e .)
        then
            _jo_log 'pip install failed; nothing stamped, the next run tries again'
            return 1
        fi
        printf '%s\n' "$want_runtime" >"$venv/.stamp-runtime"
        if (( with_test )); then
            printf '%s\n' "$want_test" >"$venv/.stamp-test"
        fi
        _jo_log "installed in $(( SECONDS - started )) s"
    fi

    # The numba kernels compile once into their cache, not in the first node that starts
    # (about 10 s): again whenever a kernel's source or the interpreter changed.
    local -a kernels
    mapfile -t kernels < <(cd "$JO_ROOT" && grep -rl --include='*.py' '^@njit' joint_observer | sort)
    want=$(cd "$JO_ROOT" && _jo_hash "${kernels[@]}" requirements.txt requirements-lock.txt)
    if [[ "$(cat "$venv/.stamp-kernels" 2>/dev/null)" != "$want" ]]; then
        _jo_log 'compiling the filter kernels (numba, once) ...'
        if (cd "$JO_ROOT" && "$venv/bin/python" -m joint_observer.cli compile >/dev/null); then
            printf '%s\n' "$want" >"$venv/.stamp-kernels"
        else
            _jo_log 'compiling the kernels failed; the first process compiles them'
        fi
    fi

    if [[ -n "$lock_fd" ]]; then
        exec {lock_fd}>&-
    fi

    # Activate (what bin/activate does, without its prompt handling).
    export VIRTUAL_ENV="$venv"
    export PATH="$venv/bin:$PATH"
    unset PYTHONHOME

    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    # The estimators multiply 2x2 and 3x3 matrices: BLAS threads only cost time there, and
    # with three node processes on two cores they cost a lot (20-50x per call under load).
    export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
    _jo_claim_domain
    _jo_log "ready in $(( SECONDS - started )) s: $("$venv/bin/python" -c 'import sys; print(sys.version.split()[0])'), ROS_DOMAIN_ID=$ROS_DOMAIN_ID, discovery $ROS_AUTOMATIC_DISCOVERY_RANGE"
}

_jo_venv_main "$@"
