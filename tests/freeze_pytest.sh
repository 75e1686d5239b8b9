#!/usr/bin/env bash
# Run pytest on the given tests while pytest and every process below it (the services the tests
# start, and the children `hexfault up` starts in sessions of their own) stop now and then, as
# this project's shared VM stops for ~2 s at times (host CPU steal). A timing test that passes
# here tells a stopped machine from a slow service (tests/support.py StallMeter); one that fails
# here would flake in CI. Not part of `make test`. A test that stops its own children
# (test_isolation's stalled consumer) fails here by design: the SIGCONT resumes them too.
#
#   tests/freeze_pytest.sh tests/e2e/test_failures.py -k two_workers
#
# Environment: FREEZE_AFTER_S (default 4: let the processes start), FREEZE_S (0.6), RUN_S
# (0.5: between stops), FREEZES (25).
set -u
cd "$(dirname "$0")/.."
py=.venv/bin/python
[ -x "$py" ] || py=python3
"$py" -m pytest -q -p no:cacheprovider "$@" &
pid=$!

tree() {  # $1 and all its descendants, parents first
  local p
  echo "$1"
  for p in $(pgrep -P "$1"); do tree "$p"; done
}

sleep "${FREEZE_AFTER_S:-4}"
for _ in $(seq 1 "${FREEZES:-25}"); do
  kill -0 "$pid" 2>/dev/null || break
  pids=$(tree "$pid")
  # shellcheck disable=SC2086
  kill -STOP $pids 2>/dev/null
  sleep "${FREEZE_S:-0.6}"
  # shellcheck disable=SC2086
  kill -CONT $pids 2>/dev/null
  sleep "${RUN_S:-0.5}"
done
wait "$pid"
