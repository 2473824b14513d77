#!/usr/bin/env bash
# The README's two commands on every Python a Jazzy user may have, each from a fresh clone.
#
#   ./scripts/pythons.sh                            # 3.10 3.12 3.13: demo + whole suite
#   ./scripts/pythons.sh 3.12                       # one Python
#   ./scripts/pythons.sh 3.10 3.13 -- test/test_lock.py test/test_cli.py -q   # part of it
#   ./scripts/pythons.sh --no-suite 3.13            # install + demo only
#
# For each Python (found by scripts/_python.sh: python3.X on PATH, else pyenv's): a clone of
# this checkout's HEAD (committed work only) in a temp dir, then there
# `JOINT_OBSERVER_PYTHON=... ./scripts/demo.sh --duration 3` (it builds .venv from
# requirements-lock.txt and exits 1 unless the loop closed) and `./scripts/test.sh ARGS`
# (ARGS after `--`; none: the whole suite). One line per Python at the end; exit 1 if any
# step failed. Logs stay in the printed directory; the clones are removed unless
# JOINT_OBSERVER_KEEP=1. Not in CI (the whole suite is about 11 min per Python on 2 idle
# cores); run by hand after a lock upgrade or a change of requirements.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
. "$root/scripts/_python.sh"

minors=()
suite=1
while (( $# )); do
    case "$1" in
        --) shift; break ;;
        --no-suite) suite=0 ;;
        3.*) minors+=("$1") ;;
        *) printf 'usage: %s [--no-suite] [3.X ...] [-- pytest args]\n' "$0" >&2; exit 2 ;;
    esac
    shift
done
(( ${#minors[@]} )) || minors=(3.10 3.12 3.13)
head=$(git -C "$root" rev-parse HEAD)
work=$(mktemp -d "${TMPDIR:-/tmp}/joint_observer-pythons.XXXXXX")
log() { printf '[pythons] %s\n' "$*" >&2; }
log "HEAD $head, logs in $work"

summary=()
failed=0
for minor in "${minors[@]}"; do
    if ! python=$(_jo_find_python "$minor"); then
        summary+=("python$minor: not found (PATH, pyenv)")
        failed=1
        continue
    fi
    clone="$work/py$minor"
    git init --quiet "$clone"
    git -C "$clone" fetch --quiet "$root" "$head"
    git -C "$clone" checkout --quiet --detach FETCH_HEAD
    line="python$minor ($("$python" -c 'import sys; print(sys.version.split()[0])'))"
    started=$SECONDS
    log "$line: demo (installs .venv first) ..."
    if (cd "$clone" && JOINT_OBSERVER_PYTHON=$python ./scripts/demo.sh --duration 3) \
            >"$work/demo-$minor.log" 2>&1 && grep -q 'loop closed' "$work/demo-$minor.log"; then
        line+=": demo loop closed ($(( SECONDS - started )) s with the install)"
    else
        line+=": demo FAILED ($(grep -v 'is ignored' "$work/demo-$minor.log" | tail -1))"
        failed=1
    fi
    "$clone/.venv/bin/python" -m pip freeze --all --exclude-editable >"$work/freeze-$minor.txt" \
        2>/dev/null || true
    if (( suite )); then
        started=$SECONDS
        log "python$minor: ./scripts/test.sh $* ..."
        if (cd "$clone" && JOINT_OBSERVER_PYTHON=$python ./scripts/test.sh "$@") \
                >"$work/suite-$minor.log" 2>&1; then
            verdict=passed
        else
            verdict=FAILED
            failed=1
        fi
        tally=$(grep -E '^=* ?[0-9]+ (passed|failed|error).* in [0-9.]+s' "$work/suite-$minor.log" |
                tail -1 | tr -d '=' | sed 's/^ *//; s/ *$//')
        line+="; suite${*:+ ($*)} $verdict: ${tally:-no pytest summary, see the log} ($(( SECONDS - started )) s)"
    fi
    summary+=("$line")
    log "$line"
    [[ "${JOINT_OBSERVER_KEEP:-0}" == 1 ]] || rm -rf "$clone"
done
printf '%s\n' "${summary[@]}"
exit "$failed"
