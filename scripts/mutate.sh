#!/usr/bin/env bash
# Mutation testing of the ROS-free core (core/estimators, model, design, control,
# analysis) with mutmut, configured in pyproject.toml [tool.mutmut]. Not run in CI: a
# full run takes about an hour on one core (README, "Developing").
#
# mutmut is not in requirements-test.txt (CI never installs it): this script installs the
# pinned version into .venv on first use. Arguments go to mutmut; with none it runs
#   mutmut run --max-children $JOINT_OBSERVER_MUTMUT_CHILDREN (default 1)
# and prints the score per file. Examples:
#   ./scripts/mutate.sh                                   # the whole run, then the score
#   ./scripts/mutate.sh run 'joint_observer.core.linear.system.*' # (re)test some mutants only
#   ./scripts/mutate.sh results                           # the survivors, by name
#   ./scripts/mutate.sh show NAME                         # one mutant's diff
#   ./scripts/mutate.sh score                             # the score of what mutants/ holds
# mutants/ (gitignored) keeps the results between runs, and mutmut re-tests only mutants
# it has no result for, in functions that changed, or named on the command line: after
# adding tests, name the survivors (`run NAME...`) or delete mutants/ for a fresh score.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/_venv.sh" --test
cd "$JO_ROOT"

MUTMUT_VERSION=3.8.1
if [[ "$(python -c 'import importlib.metadata as m; print(m.version("mutmut"))' 2>/dev/null)" \
        != "$MUTMUT_VERSION" ]]; then
    printf '[mutate] installing mutmut==%s into %s\n' "$MUTMUT_VERSION" "$VIRTUAL_ENV" >&2
    python -m pip install --quiet "mutmut==$MUTMUT_VERSION"
fi

score() {  # killed / survived / ... per mutated file, from mutants/*.meta
    python - <<'PY'
from mutmut.__main__ import SourceFileMutationData, walk_mutatable_files
from mutmut.stats import collect_stat

rows, total = [], None
for path in sorted(walk_mutatable_files()):
    data = SourceFileMutationData(path=path)
    data.load()
    stat = collect_stat(data)
    rows.append((str(path), stat))
    total = stat if total is None else type(stat)(
        **{k: getattr(total, k) + getattr(stat, k) for k in vars(stat)})
print(f'{"file":52} {"mutants":>7} {"killed":>6} {"survived":>8} {"timeout":>7} '
      f'{"suspicious":>10} {"no tests":>8} {"unchecked":>9} {"score":>6}')
for name, s in [*rows, ('total', total)]:
    checked = s.total - s.not_checked - s.skipped
    score = f'{100 * s.killed / checked:.1f}%' if checked else '-'
    print(f'{name:52} {s.total:7} {s.killed:6} {s.survived:8} {s.timeout:7} '
          f'{s.suspicious:10} {s.no_tests:8} {s.not_checked:9} {score:>6}')
print('score: killed / checked (survived, timeout, suspicious and no-tests count against)')
PY
}

if (( $# == 0 )); then
    set -- run --max-children "${JOINT_OBSERVER_MUTMUT_CHILDREN:-1}"
fi
if [[ "$1" == score ]]; then
    score
    exit 0
fi
if [[ "$1" == run && " $* " != *' --max-children'* ]]; then
    set -- run --max-children "${JOINT_OBSERVER_MUTMUT_CHILDREN:-1}" "${@:2}"
fi
started=$SECONDS
status=0
mutmut "$@" || status=$?
if [[ "$1" == run ]]; then
    printf '[mutate] mutmut %s: %d s\n' "$*" "$(( SECONDS - started ))" >&2
    score
fi
exit "$status"
