# shellcheck shell=bash
# Sourced by scripts/lock.sh and scripts/pythons.sh: `_jo_find_python 3.12` prints the path
# of a Python 3.12 that actually runs and has venv + ensurepip (python3.12 on PATH, else
# pyenv's ~/.pyenv/versions/3.12.*/bin/python3.12, the newest first), or fails. A pyenv shim
# exists even when its version is not selected, so every candidate is run, not just found.

_jo_find_python() {
    local minor=$1 candidate
    local -a candidates=()
    candidate=$(command -v "python$minor" 2>/dev/null) && candidates+=("$candidate")
    local pyenv_root=${PYENV_ROOT:-$HOME/.pyenv}
    mapfile -t -O "${#candidates[@]}" candidates < <(
        ls -1d "$pyenv_root"/versions/"$minor".*/bin/"python$minor" 2>/dev/null | sort -rV)
    for candidate in "${candidates[@]}"; do
        if "$candidate" -c "import sys, venv, ensurepip
sys.exit(0 if '%d.%d' % sys.version_info[:2] == '$minor' else 1)" >/dev/null 2>&1; then
            "$candidate" -c 'import sys; print(sys.executable)'
            return 0
        fi
    done
    return 1
}
