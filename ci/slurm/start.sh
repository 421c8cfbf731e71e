#!/usr/bin/env bash
# Starts a throwaway one-node Slurm cluster (munged, slurmctld, slurmd) whose every file lives in
# DIR, for tests: `ci/slurm/start.sh DIR`, then `export SLURM_CONF=DIR/slurm.conf` for the client
# commands, and `ci/slurm/stop.sh DIR` to end it. Needs root and Debian's slurmctld, slurmd,
# slurm-client and munge packages (ci/install-deps.sh). Runs without systemd.
#
# It uses its own munge socket and key and its own ports, so a system munged or Slurm on the same
# machine is left alone. The node has one fake GPU (a GRES backed by /dev/null) so that jobs asking
# for `--gres=gpu:1` can run. Exits 0 once the node is idle; on failure it prints the daemons' logs,
# stops what it started and exits 1.
set -euo pipefail

if [ $# -ne 1 ]; then
    echo "usage: $0 DIR" >&2
    exit 2
fi
mkdir -p "$1"
dir=$(cd "$1" && pwd)
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# Overridable when these ports are taken.
ctld_port=${PHYSSPLAT_SLURMCTLD_PORT:-16817}
slurmd_port=${PHYSSPLAT_SLURMD_PORT:-16818}

for tool in munged slurmctld slurmd sinfo; do
    if ! command -v "$tool" >/dev/null 2>&1 && [ ! -x "/usr/sbin/$tool" ]; then
        echo "$0: $tool is not installed (apt-get install slurmctld slurmd slurm-client munge)" >&2
        exit 1
    fi
done
export PATH="$PATH:/usr/sbin:/sbin"
if [ "$(id -u)" -ne 0 ]; then
    echo "$0: needs root (the daemons run as root and munged as user munge)" >&2
    exit 1
fi

fail() {
    echo "$0: $*" >&2
    for log in "$dir"/log/*.log; do
        [ -f "$log" ] || continue
        echo "--- $log" >&2
        tail -n 30 "$log" >&2
    done
    "$here/stop.sh" "$dir" || true
    exit 1
}

# munged refuses folders that other users can write, and runs as user munge: the folders it uses
# must be reachable by it.
chmod 755 "$dir"
mkdir -p "$dir/munge" "$dir/log" "$dir/state" "$dir/spool" "$dir/dev"
# Clients reach the socket through this folder: it must be searchable by all.
chmod 755 "$dir/munge"
if [ ! -f "$dir/munge/munge.key" ]; then
    dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
fi
chmod 600 "$dir/munge/munge.key"
chown -R munge:munge "$dir/munge"
runuser -u munge -- munged \
    --socket="$dir/munge/munge.socket" \
    --key-file="$dir/munge/munge.key" \
    --pid-file="$dir/munge/munged.pid" \
    --log-file="$dir/munge/munged.log" \
    --seed-file="$dir/munge/munged.seed" ||
    fail "munged did not start (log: $dir/munge/munged.log)"

host=$(hostname -s)
# The node's real CPU and memory layout, as slurmd sees it; the second line is its uptime.
node=$(slurmd -C | head -n 1)
case "$node" in
    NodeName=*) ;;
    *) fail "unexpected \`slurmd -C\` output: $node" ;;
esac
# A GPU GRES needs a device file; slurmd only checks that it exists.
ln -sf /dev/null "$dir/dev/nvidia0"

cat >"$dir/slurm.conf" <<EOF
# A one-node test cluster written by ci/slurm/start.sh.
ClusterName=physsplat-test
SlurmctldHost=$host
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
# A short credential lifetime lets a requeued job start again within seconds instead of 120 s.
AuthInfo=cred_expire=5,socket=$dir/munge/munge.socket
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool/slurmd-%n
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
# Without a default, one job takes all the node's memory and the others wait.
DefMemPerCPU=512
SchedulerParameters=batch_sched_delay=0,bf_interval=1,sched_interval=5
MailProg=/bin/true
ReturnToService=2
MinJobAge=300
KillWait=30
GresTypes=gpu
$node Gres=gpu:1 State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
cat >"$dir/gres.conf" <<EOF
NodeName=$host Name=gpu File=$dir/dev/nvidia0
EOF

export SLURM_CONF="$dir/slurm.conf"
slurmctld -f "$SLURM_CONF" || fail "slurmctld did not start"
slurmd -f "$SLURM_CONF" || fail "slurmd did not start"

# Bounded in wall time: without a controller each sinfo waits for its own message timeout, so a
# count of tries could take hours. A controller that died (a port in use, say) fails at once.
deadline=$((SECONDS + 30))
state=
while [ "$SECONDS" -lt "$deadline" ]; do
    if ! kill -0 "$(cat "$dir/slurmctld.pid" 2>/dev/null || echo 0)" 2>/dev/null; then
        fail "slurmctld exited (is port $ctld_port in use? set PHYSSPLAT_SLURMCTLD_PORT)"
    fi
    state=$(timeout 5 sinfo -h -N -o %T 2>/dev/null | head -n 1 || true)
    if [ "$state" = "idle" ]; then
        echo "slurm: node $host idle (SLURM_CONF=$SLURM_CONF)" >&2
        exit 0
    fi
    sleep 0.1
done
fail "the node did not become idle within 30 s (state: ${state:-none})"
