# Shared by deploy/chaos.sh and deploy/soak.sh (sourced, not run).

# Starts `$dmloc run "${config_args[@]}"` in the background with its log in
# "$work/run.log", sets run_pid, and returns once the daemon says the pose stream is live
# (exits the script if it dies first or is not ready within 120 s).
start_dmloc_run() {
    "$dmloc" run "${config_args[@]}" 2>"$work/run.log" &
    run_pid=$!
    for _ in $(seq 1200); do
        grep -q "ready: the pose stream is live" "$work/run.log" && return 0
        kill -0 "$run_pid" 2>/dev/null || { echo "dmloc run did not start:"; cat "$work/run.log"; exit 1; }
        sleep 0.1
    done
    echo "dmloc run not ready in 120 s"
    exit 1
}
