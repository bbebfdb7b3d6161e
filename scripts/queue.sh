#!/usr/bin/env bash
# One experiment at a time, from a queue file that can be edited while it runs: the session's
# experiment queue on a 2-core machine (docs/development.md, "Running experiments").
#   bash scripts/queue.sh QUEUE
#   nohup setsid bash scripts/queue.sh /work/queue.txt > /dev/null 2>&1 &     # detached, outlives the shell
# QUEUE holds one run a line, "DIR<TAB>COMMAND": the fixed-commit worktree it runs in and its command,
# e.g. "/work/herkit-exp<TAB>.venv/bin/herkit sweep experiments/td3-pnp.toml --seeds 2 --jobs 1" or
# ".venv/bin/python benchmarks/time_to_solve.py experiments/time-to-solve-push.toml --baseline fp32 ...".
# Blank lines and comments (# first) are skipped. The file is read again before each run, so lines
# appended, removed or reordered meanwhile count; a line that ran (whatever its exit status) goes to
# QUEUE.done, and a line equal to one there never runs (to run a command again, make its line differ,
# e.g. a trailing "# again"). Each command runs in its own bash, stdin from /dev/null. QUEUE.log gets
# each run's start, exit status and end, and its output. The queue ends when no line is left to run.
set -uo pipefail
[ $# -eq 1 ] || { sed -n 2,13p "$0"; exit 2; }
queue=$1 done_file="$1.done" log="$1.log"
[ -f "$queue" ] || { echo "queue: no file $queue" >&2; exit 1; }
touch "$done_file"
stamp() { date -u +%T; }
while true; do
  line=$(tr -d '\r' < "$queue" | grep -v -e '^[[:space:]]*$' -e '^[[:space:]]*#' | grep -vxF -f "$done_file" | head -1)
  [ -z "$line" ] && { echo "$(stamp) queue empty" >> "$log"; exit 0; }
  case $line in
    *$'\t'*) dir=${line%%$'\t'*} cmd=${line#*$'\t'} ;;
    *) echo "$(stamp) skipped, no tab between DIR and COMMAND: $line" >> "$log"; echo "$line" >> "$done_file"; continue ;;
  esac
  echo "$(stamp) start: $line" >> "$log"
  (cd "$dir" && exec bash -c "$cmd") < /dev/null >> "$log" 2>&1
  rc=$?  # before any other expansion: $(stamp) would set $? to date's
  echo "$(stamp) rc=$rc done: $line" >> "$log"
  echo "$line" >> "$done_file"
done
