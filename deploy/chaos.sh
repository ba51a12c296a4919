#!/usr/bin/env bash
# Chaos run: `dmloc run` on a config (default: the embedded one) while a random running
# service (grid, inference or ingest) is SIGKILLed every INTERVAL seconds for MINUTES
# minutes. Prints every kill, then the kills, the restarts per service, the longest gap
# between two poses as a client receives them, and whether the daemon gave up.
#
#   deploy/chaos.sh [--interval 5] [--minutes 5 | --duration-s S] [--config FILE]
#                   [--bin-dir target/release] [--prefix P] [--seed N] [--max-gap-s 1.0]
#
# Exit status 0 when the daemon never gave up and no gap exceeded --max-gap-s.
# Needs jq. Run it from the workspace root (the embedded config's model path is relative).
set -euo pipefail
# shellcheck source=deploy/lib.sh
. "$(dirname "$0")/lib.sh"

interval=5
duration_s=300
config=""
bin_dir=target/release
prefix="dmloc_chaos_$$"
seed=""
max_gap_s=1.0

while (($#)); do
    case "$1" in
    --interval) interval=$2; shift 2 ;;
    --minutes) duration_s=$(awk -v m="$2" 'BEGIN { printf "%d", m * 60 }'); shift 2 ;;
    --duration-s) duration_s=$2; shift 2 ;;
    --config) config=$2; shift 2 ;;
    --bin-dir) bin_dir=$2; shift 2 ;;
    --prefix) prefix=$2; shift 2 ;;
    --seed) seed=$2; shift 2 ;;
    --max-gap-s) max_gap_s=$2; shift 2 ;;
    -h | --help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "chaos.sh: unknown argument $1 (try --help)" >&2; exit 2 ;;
    esac
done
command -v jq >/dev/null || { echo "chaos.sh: needs jq" >&2; exit 2; }
dmloc="$bin_dir/dmloc"
[[ -x $dmloc ]] || { echo "chaos.sh: $dmloc not found: cargo build --release, or --bin-dir" >&2; exit 2; }
[[ -n $seed ]] && RANDOM=$seed

work=$(mktemp -d)
run_pid=""
echo_pid=""
cleanup() {
    [[ -n $echo_pid ]] && kill "$echo_pid" 2>/dev/null || true
    if [[ -n $run_pid ]] && kill -0 "$run_pid" 2>/dev/null; then
        kill -TERM "$run_pid" 2>/dev/null || true
        wait "$run_pid" 2>/dev/null || true
    fi
    rm -rf "$work"
}
trap cleanup EXIT
export DMLOC_PREFIX=$prefix

config_args=()
[[ -n $config ]] && config_args=(--config "$config")
# Ready: the daemon says so once the pose stream is live.
start_dmloc_run

"$dmloc" echo pose >"$work/poses.jsonl" 2>"$work/echo.log" &
echo_pid=$!
sleep 1

roles=(grid inference ingest)
kills=0
gave_up=no
start=$SECONDS
echo "chaos: prefix $prefix, a random service SIGKILLed every $interval s for $duration_s s"
while ((SECONDS - start < duration_s)); do
    sleep "$interval"
    if ! kill -0 "$run_pid" 2>/dev/null; then
        gave_up=yes
        break
    fi
    health=$("$dmloc" echo health -n 1 --idle-timeout-s 3 2>/dev/null) || continue
    role=${roles[RANDOM % 3]}
    pid=$(jq -r --arg n "$role" \
        '.services[] | select(.name == $n and .state == "running") | .pid' <<<"$health")
    if [[ -n $pid && $pid != 0 ]] && kill -KILL "$pid" 2>/dev/null; then
        kills=$((kills + 1))
        echo "t=$((SECONDS - start)) s: killed $role (pid $pid)"
    fi
done
sleep 2
kill -0 "$run_pid" 2>/dev/null || gave_up=yes
grep -q "giving up" "$work/run.log" && gave_up=yes

restarts=$("$dmloc" echo health -n 1 --idle-timeout-s 3 2>/dev/null |
    jq -r '[.services[] | "\(.name) \(.restarts)"] | join(", ")' || echo "(no health: the daemon is down)")
# The longest time between two poses as received, over the whole chaos window.
read -r poses max_gap_s_seen < <(jq -r '.received_ns' "$work/poses.jsonl" |
    awk 'NR > 1 { g = $1 - p; if (g > m) m = g } { p = $1; n++ }
         END { printf "%d %.3f\n", n, m / 1e9 }')

echo "kills: $kills"
echo "restarts: $restarts"
echo "poses received: $poses"
echo "max pose gap: $max_gap_s_seen s"
echo "gave up: $gave_up"
if [[ $gave_up == yes ]]; then
    grep -E "giving up|failed" "$work/run.log" | tail -3
    exit 1
fi
awk -v g="$max_gap_s_seen" -v m="$max_gap_s" 'BEGIN { exit !(g <= m) }' ||
    { echo "a pose gap exceeded $max_gap_s s"; exit 1; }
