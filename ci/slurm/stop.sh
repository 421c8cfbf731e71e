#!/usr/bin/env bash
# Stops the cluster that `ci/slurm/start.sh DIR` started: cancels its jobs, then ends slurmd,
# slurmctld and munged by their pid files in DIR (SIGTERM, then SIGKILL after 10 s). Leaves every
# other process alone. Safe to run twice, or after a start that failed half way.
set -uo pipefail

if [ $# -ne 1 ]; then
    echo "usage: $0 DIR" >&2
    exit 2
fi
dir=$(cd "$1" 2>/dev/null && pwd) || exit 0
export PATH="$PATH:/usr/sbin:/sbin"
export SLURM_CONF="$dir/slurm.conf"

# Running jobs keep their slurmstepd after slurmd ends: cancel them first.
if [ -f "$dir/slurmctld.pid" ] && [ -f "$SLURM_CONF" ]; then
    jobs=$(timeout 10 squeue -h -o %A 2>/dev/null | sort -u || true)
    if [ -n "$jobs" ]; then
        # shellcheck disable=SC2086 # one job id per word
        timeout 10 scancel $jobs 2>/dev/null || true
        for _ in $(seq 1 50); do
            [ -z "$(timeout 5 squeue -h -t running,completing -o %A 2>/dev/null)" ] && break
            sleep 0.2
        done
    fi
fi

stop_pid_file() {
    local file=$1 pid
    [ -f "$file" ] || return 0
    pid=$(cat "$file" 2>/dev/null || true)
    case "$pid" in
        '' | *[!0-9]*) rm -f "$file"; return 0 ;;
    esac
    if kill -TERM "$pid" 2>/dev/null; then
        for _ in $(seq 1 100); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.1
        done
        kill -KILL "$pid" 2>/dev/null || true
    fi
    rm -f "$file"
}

stop_pid_file "$dir/slurmd.pid"
stop_pid_file "$dir/slurmctld.pid"
stop_pid_file "$dir/munge/munged.pid"
exit 0
