#!/usr/bin/env bash
# A single-node SLURM cluster on this machine, for trying `ldectl sweep run --executor slurm`
# and for the integration test (tests/test_slurm.py).
#
#   scripts/slurm-local.sh up     install slurm-wlm and munge (Debian/Ubuntu, as root), configure, start
#   scripts/slurm-local.sh down   stop the daemons (the packages and the config stay)
#
# The cluster: munged, slurmctld and slurmd; one node (this host, all its CPUs and memory),
# one default partition; no cgroups (proctrack/linuxproc, task/none), no accounting storage
# (job states come from squeue). Everything runs as root. Fails loudly when apt-get is missing.
set -euo pipefail

CONF_DIR=/etc/slurm
STATE_DIR=/var/spool/slurmctld
SPOOL_DIR=/var/spool/slurmd
LOG_DIR=/var/log/slurm
RUN_DIR=/run/slurm

die() { echo "slurm-local: $*" >&2; exit 1; }

install_packages() {
    if command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v munged >/dev/null \
        && command -v sbatch >/dev/null; then
        return
    fi
    [ "$(id -u)" = 0 ] || die "installing slurm-wlm and munge needs root"
    command -v apt-get >/dev/null || die "apt-get not found: install slurm-wlm and munge with your package manager"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q || die "apt-get update failed"
    apt-get install -y -q --no-install-recommends slurm-wlm munge || die "apt-get install slurm-wlm munge failed"
}

start_munge() {
    mkdir -p /etc/munge /var/lib/munge /var/log/munge /run/munge
    if [ ! -s /etc/munge/munge.key ]; then
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
    chown -R munge:munge /etc/munge /var/lib/munge /var/log/munge /run/munge 2>/dev/null || true
    chmod 0700 /etc/munge
    chmod 0400 /etc/munge/munge.key
    if ! munge -n </dev/null >/dev/null 2>&1; then
        if id munge >/dev/null 2>&1; then
            su -s /bin/sh munge -c "munged" || munged --force
        else
            munged --force
        fi
    fi
    for _ in $(seq 20); do munge -n </dev/null >/dev/null 2>&1 && return; sleep 0.5; done
    die "munged does not answer"
}

write_config() {
    local host cpus mem
    host=$(hostname -s)
    cpus=$(nproc)
    mem=$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)
    mkdir -p "$CONF_DIR" "$STATE_DIR" "$SPOOL_DIR" "$LOG_DIR" "$RUN_DIR"
    cat >"$CONF_DIR/slurm.conf" <<EOF
# Written by ldectl scripts/slurm-local.sh: a single-node cluster on $host.
ClusterName=ldectl-local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
ReturnToService=2
JobRequeue=1
SlurmctldPidFile=$RUN_DIR/slurmctld.pid
SlurmdPidFile=$RUN_DIR/slurmd.pid
SlurmctldLogFile=$LOG_DIR/slurmctld.log
SlurmdLogFile=$LOG_DIR/slurmd.log
StateSaveLocation=$STATE_DIR
SlurmdSpoolDir=$SPOOL_DIR
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerParameters=sched_interval=2
MinJobAge=30
KillWait=10
InactiveLimit=0
SlurmctldTimeout=30
SlurmdTimeout=30
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
    rm -f "$CONF_DIR/cgroup.conf"
}

wait_up() {
    for _ in $(seq 60); do
        if scontrol ping 2>/dev/null | grep -q UP && sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then
            return
        fi
        sleep 0.5
    done
    tail -n 20 "$LOG_DIR/slurmctld.log" "$LOG_DIR/slurmd.log" >&2 || true
    die "the cluster did not come up (logs above)"
}

up() {
    install_packages
    start_munge
    write_config
    running slurmctld || slurmctld
    running slurmd || slurmd
    sleep 1
    scontrol update nodename="$(hostname -s)" state=resume >/dev/null 2>&1 || true
    wait_up
    echo "slurm-local: up: $(sinfo -h -o '%P %D node(s) %c CPUs %T')"
}

# A daemon is running when the pid in its pid file is alive.
running() {
    local pidfile="$RUN_DIR/$1.pid"
    [ -s "$pidfile" ] && kill -0 "$(cat "$pidfile")" 2>/dev/null
}

down() {
    for daemon in slurmd slurmctld; do
        if running "$daemon"; then
            kill "$(cat "$RUN_DIR/$daemon.pid")"
        fi
    done
    echo "slurm-local: down"
}

case "${1:-}" in
    up) up ;;
    down) down ;;
    *) echo "usage: $0 up|down" >&2; exit 2 ;;
esac
