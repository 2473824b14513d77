#!/usr/bin/env bash
# Upgrades requirements-lock.txt, the exact versions scripts/_venv.sh installs (`pip -c`).
#
#   ./scripts/lock.sh                          # the whole suite on every Python
#   ./scripts/lock.sh test/test_lint.py -q     # arguments go to scripts/test.sh (pytest)
#   JOINT_OBSERVER_LOCK_PYTHONS="3.11 3.12" ./scripts/lock.sh
#
# For each Python (JOINT_OBSERVER_LOCK_PYTHONS, default 3.10 3.11 3.12 3.13, each found by
# scripts/_python.sh; one that is missing is an error, not a silent gap in the lock):
#   1. a copy of this working tree (tracked and untracked-not-ignored files) in a temp dir,
#      with an empty lock, gets a fresh .venv with the newest versions pip finds for
#      requirements.txt + requirements-test.txt; its `pip freeze --all` is kept;
#   2. the freezes are merged into one candidate lock: a package at the same version on every
#      Python is pinned bare (`numpy==2.4.6`), otherwise once per version with a python_version
#      marker (`numpy==2.2.6; python_version == "3.10"`), and a package only some Pythons
#      install carries the marker of those. Extras are not allowed in constraints files and
#      pip freeze writes none (ros-jazzy-rclpy, never ros-jazzy-rclpy[fastrtps]);
#   3. the candidate goes into each copy and the suite runs there (`scripts/test.sh "$@"`,
#      which installs exactly the candidate, then pytest);
#   4. only when every run passed is requirements-lock.txt replaced (its header names the
#      Pythons and the test command). Otherwise the lock is left as it was and the copies and
#      logs stay in the temp dir for a look.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
. "$root/scripts/_python.sh"
read -r -a minors <<<"${JOINT_OBSERVER_LOCK_PYTHONS:-3.10 3.11 3.12 3.13}"
work=$(mktemp -d "${TMPDIR:-/tmp}/joint_observer-lock.XXXXXX")
log() { printf '[lock] %s\n' "$*" >&2; }

declare -A interpreter
for minor in "${minors[@]}"; do
    if ! interpreter[$minor]=$(_jo_find_python "$minor"); then
        log "no usable python$minor (PATH, pyenv); set JOINT_OBSERVER_LOCK_PYTHONS to the ones to lock"
        exit 2
    fi
done

empty_lock='# empty: scripts/lock.sh resolves the newest versions'
install() {  # a copy of the working tree with an empty lock, its .venv, its freeze
    local minor=$1 copy="$work/py$1"
    mkdir -p "$copy"
    (cd "$root" && git ls-files -z --cached --others --exclude-standard --deduplicate) |
        (cd "$root" && xargs -0 sh -c 'for f; do [ -e "$f" ] && printf "%s\0" "$f"; done' _) |
        (cd "$root" && tar --null -T - -cf -) | tar -C "$copy" -xf -
    printf '%s\n' "$empty_lock" >"$copy/requirements-lock.txt"
    (cd "$copy" && JOINT_OBSERVER_PYTHON=${interpreter[$minor]} \
        bash -c '. scripts/_venv.sh --test') >"$work/install-$minor.log" 2>&1 &&
        "$copy/.venv/bin/python" -m pip freeze --all --exclude-editable >"$work/freeze-$minor.txt"
}
# The installs run side by side (mostly downloads and unpacking); the suites one at a time.
declare -A installing
for minor in "${minors[@]}"; do
    log "python$minor (${interpreter[$minor]}): installing the newest versions in $work/py$minor/.venv ..."
    install "$minor" &
    installing[$minor]=$!
done
for minor in "${minors[@]}"; do
    if ! wait "${installing[$minor]}"; then
        log "python$minor: the install failed (see $work/install-$minor.log); lock unchanged"
        exit 1
    fi
done

suite="./scripts/test.sh${*:+ $*}"
"${interpreter[${minors[0]}]}" - "$work/candidate.txt" "$suite" "${minors[@]}" <<'PY'
"""Merge the per-Python freezes (work/freeze-<minor>.txt) into one constraints file."""
import re
import sys
from datetime import datetime, timezone
from pathlib import Path

out, suite, *minors = sys.argv[1:]
work = Path(out).parent
versions: dict[str, dict[str, str]] = {}  # canonical name -> minor -> version
for minor in minors:
    for line in (work / f'freeze-{minor}.txt').read_text(encoding='utf-8').splitlines():
        line = line.split('#')[0].strip()
        if not line:
            continue
        name, sep, version = line.partition('==')
        if not sep:
            sys.exit(f'python{minor}: pip freeze wrote {line!r}, not name==version')
        versions.setdefault(re.sub(r'[-_.]+', '-', name).lower(), {})[minor] = version


def marker(group: list[str]) -> str:
    if group == minors:
        return ''
    return '; ' + ' or '.join(f'python_version == "{m}"' for m in group)


lines = []
for name in sorted(versions):
    by_version: dict[str, list[str]] = {}
    for minor in minors:
        if minor in versions[name]:
            by_version.setdefault(versions[name][minor], []).append(minor)
    lines += [f'{name}=={v}{marker(group)}' for v, group in sorted(by_version.items(),
                                                                    key=lambda kv: kv[1])]
today = datetime.now(timezone.utc).strftime('%Y-%m-%d')
header = f"""\
# The exact versions the suite passed with: every package pip installs for requirements.txt
# and requirements-test.txt, transitive ones and pip itself included, on Linux x86_64.
# scripts/_venv.sh installs with `pip install -c requirements-lock.txt`; requirements.txt
# keeps the lower bounds. Written by scripts/lock.sh on {today}; do not edit by hand.
# A version that differs between the Pythons carries a python_version marker.
# pythons: {' '.join(minors)}
# suite: {suite}
"""
Path(out).write_text(header + '\n'.join(lines) + '\n', encoding='utf-8')
PY

failed=()
for minor in "${minors[@]}"; do
    copy="$work/py$minor"
    cp "$work/candidate.txt" "$copy/requirements-lock.txt"
    log "python$minor: $suite (log: $work/suite-$minor.log) ..."
    if (cd "$copy" && JOINT_OBSERVER_PYTHON=${interpreter[$minor]} \
            ./scripts/test.sh "$@" >"$work/suite-$minor.log" 2>&1); then
        log "python$minor: passed: $(grep -E '^=* ?[0-9]+ (passed|failed).* in [0-9.]+s' "$work/suite-$minor.log" | tail -1)"
    else
        log "python$minor: FAILED: $(tail -1 "$work/suite-$minor.log")"
        failed+=("$minor")
    fi
done
if (( ${#failed[@]} )); then
    log "the suite failed on python ${failed[*]}: requirements-lock.txt unchanged; logs and copies in $work"
    exit 1
fi
cp "$work/candidate.txt" "$root/requirements-lock.txt"
log "wrote $root/requirements-lock.txt ($(grep -cv '^#' "$root/requirements-lock.txt") pins); changes:"
git -C "$root" --no-pager diff --stat -- requirements-lock.txt >&2 || true
rm -rf "$work"
