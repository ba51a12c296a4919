#!/usr/bin/env bash
# Soak run: `dmloc run` on a config (default: the embedded one) at the config's real-time
# factor for MINUTES minutes, sampling every SAMPLE seconds the resident memory of every
# process of the graph and the space iceoryx2 uses (`/dev/shm` and its metadata directory),
# and recording the pose stream as a client receives it.
#
#   deploy/soak.sh [--minutes 30 | --duration-s S] [--config FILE] [--bin-dir target/release]
#                  [--prefix P] [--out DIR] [--sample-s 60] [--max-gap-s 1.0]
#
# The source stops at the end of its trajectory (the sim drive and a replay are finite).
# To keep the graph at sensor rate for the whole soak, once the supervisor's own
# camera-ingest has finished the script runs the same camera-ingest binary itself, on the
# same prefix and config, lap after lap until the end: each lap starts the drive over, the
# grid follows the restarted stream (its stamps jump back), and the supervisor counts the
# lap's frames as refused (not its child's) without acting on them. Grid, inference and
# supervisor are the same processes from start to end.
#
# Writes into --out (default: a new temporary directory, kept): rss.csv (t_s, process,
# pid, rss_kib, anon_kib, shmem_kib), shm.csv (t_s, phase, dev_shm_kib, dev_shm_files,
# iox_kib, iox_files), poses.jsonl (`dmloc echo pose`), run.log, ingest-lap*.log,
# summary.txt. Exit status 0 when the daemon ran to the end, the resources it used were
# gone after it stopped, and no pose gap within a lap exceeded --max-gap-s.
# Needs jq. Run it from the workspace root (the embedded config's model path is relative).
set -euo pipefail
# shellcheck source=deploy/lib.sh
. "$(dirname "$0")/lib.sh"

duration_s=1800
config=""
bin_dir=target/release
prefix="dmloc_soak_$$"
out=""
sample_s=60
max_gap_s=1.0
iox_dir=/tmp/iceoryx2

while (($#)); do
    case "$1" in
    --minutes) duration_s=$(awk -v m="$2" 'BEGIN { printf "%d", m * 60 }'); shift 2 ;;
    --duration-s) duration_s=$2; shift 2 ;;
    --config) config=$2; shift 2 ;;
    --bin-dir) bin_dir=$2; shift 2 ;;
    --prefix) prefix=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --sample-s) sample_s=$2; shift 2 ;;
    --max-gap-s) max_gap_s=$2; shift 2 ;;
    -h | --help) sed -n '2,22p' "$0"; exit 0 ;;
    *) echo "soak.sh: unknown argument $1 (try --help)" >&2; exit 2 ;;
    esac
done
command -v jq >/dev/null || { echo "soak.sh: needs jq" >&2; exit 2; }
dmloc="$bin_dir/dmloc"
ingest="$bin_dir/dmloc-ingest"
for b in "$dmloc" "$ingest"; do
    [[ -x $b ]] || { echo "soak.sh: $b not found: cargo build --release, or --bin-dir" >&2; exit 2; }
done
work=${out:-$(mktemp -d)}
mkdir -p "$work"
export DMLOC_PREFIX=$prefix
config_args=()
[[ -n $config ]] && config_args=(--config "$config")

run_pid=""
echo_pid=""
lap_pid=""
stop_pid() {
    local pid=$1
    [[ -n $pid ]] && kill -0 "$pid" 2>/dev/null || return 0
    kill -TERM "$pid" 2>/dev/null || true
    wait "$pid" 2>/dev/null || true
}
cleanup() {
    stop_pid "$lap_pid"
    stop_pid "$run_pid"
    stop_pid "$echo_pid"
}
trap cleanup EXIT

start=$SECONDS
elapsed() { echo $((SECONDS - start)); }

# Space under /dev/shm and iceoryx2's metadata directory (other users of the machine count
# too: compare with the "before" line).
shm_sample() {
    local phase=$1 sk sn ik in
    sk=$(du -sk /dev/shm 2>/dev/null | cut -f1)
    sn=$(find /dev/shm -maxdepth 1 -type f 2>/dev/null | wc -l)
    ik=$(du -sk "$iox_dir" 2>/dev/null | cut -f1 || echo 0)
    in=$(find "$iox_dir" -type f 2>/dev/null | wc -l)
    echo "$(elapsed),$phase,${sk:-0},$sn,${ik:-0},$in" >>"$work/shm.csv"
}

# VmRSS, RssAnon and RssShmem (kiB) of the supervisor, its children and a running lap.
rss_sample() {
    local t pid name
    t=$(elapsed)
    for pid in $run_pid $(pgrep -P "$run_pid" 2>/dev/null || true) $lap_pid; do
        [[ -r /proc/$pid/status ]] || continue
        name=$(cat "/proc/$pid/comm" 2>/dev/null) || continue
        awk -v t="$t" -v n="$name" -v p="$pid" '
            /^VmRSS:/ { r = $2 } /^RssAnon:/ { a = $2 } /^RssShmem:/ { s = $2 }
            END { if (r != "") printf "%s,%s,%s,%s,%s,%s\n", t, n, p, r, a, s }' \
            "/proc/$pid/status" >>"$work/rss.csv"
    done
}

echo "t_s,phase,dev_shm_kib,dev_shm_files,iox_kib,iox_files" >"$work/shm.csv"
echo "t_s,process,pid,rss_kib,anon_kib,shmem_kib" >"$work/rss.csv"
find /dev/shm "$iox_dir" -type f 2>/dev/null | sort >"$work/files-before.txt"
shm_sample before

# Ready: the daemon says so once the pose stream is live.
start_dmloc_run
"$dmloc" echo pose "${config_args[@]}" >"$work/poses.jsonl" 2>"$work/echo.log" &
echo_pid=$!

echo "soak: prefix $prefix, $duration_s s, sampling every $sample_s s into $work"
start=$SECONDS
shm_sample start
rss_sample
next_sample=$sample_s
next_health=5
laps=1
own_source_done=no
gave_up=no
while (($(elapsed) < duration_s)); do
    sleep 1
    if ! kill -0 "$run_pid" 2>/dev/null; then
        gave_up=yes
        break
    fi
    if [[ $own_source_done == no ]] && (($(elapsed) >= next_health)); then
        next_health=$(($(elapsed) + 5))
        state=$("$dmloc" echo health -n 1 --idle-timeout-s 3 "${config_args[@]}" 2>/dev/null |
            jq -r '.services[] | select(.name == "ingest") | .state' || true)
        [[ $state == stopped ]] && own_source_done=yes
    fi
    # The next lap, once the previous one (the supervisor's own, then ours) has finished.
    if [[ $own_source_done == yes ]] && ! { [[ -n $lap_pid ]] && kill -0 "$lap_pid" 2>/dev/null; }; then
        [[ -n $lap_pid ]] && { wait "$lap_pid" || echo "lap $laps: camera-ingest exited $?"; }
        laps=$((laps + 1))
        "$ingest" "${config_args[@]}" 2>"$work/ingest-lap$laps.log" &
        lap_pid=$!
        echo "t=$(elapsed) s: lap $laps (camera-ingest pid $lap_pid)"
    fi
    if (($(elapsed) >= next_sample)); then
        shm_sample running
        rss_sample
        next_sample=$((next_sample + sample_s))
    fi
done
shm_sample end
rss_sample
kill -0 "$run_pid" 2>/dev/null || gave_up=yes
grep -q "giving up" "$work/run.log" && gave_up=yes
health=$("$dmloc" echo health -n 1 --idle-timeout-s 3 "${config_args[@]}" 2>/dev/null || true)
stop_pid "$lap_pid"
lap_pid=""
stop_pid "$run_pid"
stop_pid "$echo_pid"
run_pid=""
echo_pid=""
sleep 1
shm_sample after
find /dev/shm "$iox_dir" -type f 2>/dev/null | sort >"$work/files-after.txt"
left=$(comm -13 "$work/files-before.txt" "$work/files-after.txt" | wc -l)

# Gaps between two poses as received: overall, and within a lap (the pose stamps of a
# new lap jump back to the drive's start).
read -r poses max_gap max_gap_at lap_gap lap_gap_at < <(jq -r '"\(.received_ns) \(.stamp_ns)"' "$work/poses.jsonl" |
    awk 'NR > 1 { g = $1 - p; if (g > m) { m = g; mt = ($1 - t0) / 1e9 }
                  if ($2 >= s && g > lm) { lm = g; lt = ($1 - t0) / 1e9 } }
         NR == 1 { t0 = $1 } { p = $1; s = $2; n++ }
         END { printf "%d %.3f %.0f %.3f %.0f\n", n, m / 1e9, mt, lm / 1e9, lt }')

{
    echo "duration: $duration_s s, laps of the drive: $laps, prefix $prefix"
    echo "restarts: $(jq -r '[.services[] | "\(.name) \(.restarts)"] | join(", ")' <<<"$health" 2>/dev/null || echo '(no health)')"
    echo "poses received: $poses"
    echo "max pose gap: $max_gap s (at t=$max_gap_at s after the first pose)"
    echo "max pose gap within a lap: $lap_gap s (at t=$lap_gap_at s)"
    echo "RSS (kiB) per process, first and last sample:"
    awk -F, 'NR > 1 { k = $2; if (!(k in f)) f[k] = $4; l[k] = $4; if ($4 > mx[k]) mx[k] = $4 }
             END { for (k in f) printf "  %-20s first %8d  last %8d  max %8d\n", k, f[k], l[k], mx[k] }' "$work/rss.csv"
    echo "/dev/shm and $iox_dir (kiB, files):"
    awk -F, 'NR > 1 && $2 != "running" { printf "  %-8s /dev/shm %6d kiB %4d files, iceoryx2 %6d kiB %4d files\n", $2, $3, $4, $5, $6 }' "$work/shm.csv"
    echo "files left behind (present after, not before): $left"
    echo "gave up: $gave_up"
} | tee "$work/summary.txt"

[[ $gave_up == no ]] || exit 1
((left == 0)) || exit 1
awk -v g="$lap_gap" -v m="$max_gap_s" 'BEGIN { exit !(g <= m) }' ||
    { echo "a pose gap within a lap exceeded $max_gap_s s"; exit 1; }
