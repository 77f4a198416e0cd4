#!/usr/bin/env bash
# Compile cost of vlat's headers and of the project's own TUs (docs/building.md, "Compile time").
#
#   bash scripts/compile_time.sh [--cxx CXX] [--flags "FLAGS"] [--ninja-log FILE] [--top N]
#
# Table 1: a TU holding only `#include <H>` and an empty main, for vlat/vlat.hpp, every module
# umbrella and <Eigen/Dense> as a yardstick, compiled one at a time with CXX (default g++) and
# FLAGS (default "-O2 -march=native"), -std=c++20, the include directory and Eigen: user CPU
# seconds and peak RSS, from /usr/bin/time -f '%U %M'.
# Table 2 (with --ninja-log, e.g. build/test/.ninja_log after a build from scratch): the sum of
# the per-object compile times ninja recorded (wall time of each job), the wall span of the build
# and the N (default 15) heaviest objects.
set -euo pipefail
cd "$(dirname "$0")/.."
CXX=${CXX:-g++}
FLAGS="-O2 -march=native"
LOG=""
TOP=15
usage() { sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
  case "$1" in
    --cxx) CXX=$2; shift 2 ;;
    --flags) FLAGS=$2; shift 2 ;;
    --ninja-log) LOG=$2; shift 2 ;;
    --top) TOP=$2; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "compile_time.sh: unknown argument '$1' (--help lists them)" >&2; exit 2 ;;
  esac
done
case "$TOP" in ''|*[!0-9]*) echo "compile_time.sh: --top takes a whole number, not '$TOP'" >&2; exit 2 ;; esac
[ -x /usr/bin/time ] || { echo "compile_time.sh: needs /usr/bin/time (Debian package 'time')" >&2; exit 2; }
EIGEN=$(pkg-config --cflags eigen3 2>/dev/null || echo "-I/usr/include/eigen3")

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
echo "$CXX $($CXX -dumpversion), flags: $FLAGS -std=c++20, $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg)"
echo
echo "| header | CPU s | peak RSS MB |"
echo "|---|---:|---:|"
headers="vlat/vlat.hpp"
for f in include/vlat/*.hpp; do
  h=${f#include/}
  [ "$h" = vlat/vlat.hpp ] || headers="$headers $h"
done
for h in $headers Eigen/Dense; do
  printf '#include <%s>\nint main() {}\n' "$h" > "$tmp/tu.cpp"
  # shellcheck disable=SC2086
  /usr/bin/time -o "$tmp/t" -f '%U %M' $CXX $FLAGS -std=c++20 -Iinclude $EIGEN -c "$tmp/tu.cpp" -o "$tmp/tu.o"
  read -r cpu rss < "$tmp/t"
  printf '| `%s` | %s | %d |\n' "$h" "$cpu" $((rss / 1024))
done

if [ -n "$LOG" ]; then
  [ -f "$LOG" ] || { echo "compile_time.sh: no ninja log at $LOG" >&2; exit 2; }
  echo
  python3 - "$LOG" "$TOP" <<'EOF'
import sys
log, top = sys.argv[1], int(sys.argv[2])
jobs = {}
for line in open(log):
    if line.startswith('#'):
        continue
    start, end, _, target, _ = line.rstrip('\n').split('\t')
    jobs[target] = (int(start), int(end))  # a later line for the same target replaces the earlier
objs = {t: (e - s) / 1000 for t, (s, e) in jobs.items() if t.endswith('.o')}
span = (max(e for _, e in jobs.values()) - min(s for s, _ in jobs.values())) / 1000 if jobs else 0
print(f"{len(objs)} objects, {sum(objs.values()):.0f} s of compile jobs, build span {span:.0f} s wall")
print()
print("| object | s |")
print("|---|---:|")
for t, d in sorted(objs.items(), key=lambda x: -x[1])[:top]:
    print(f"| `{t}` | {d:.1f} |")
EOF
fi
