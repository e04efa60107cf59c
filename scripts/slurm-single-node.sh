#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for tests/sweep_slurm.rs (and for trying
# `oac2 sweep run --backend slurm` without a cluster). Needs root and Debian's packages.
#
#   scripts/slurm-single-node.sh start   install (once) slurmctld, slurmd, slurm-client and
#                                         munge, write the config, start the daemons, wait for
#                                         the node to be idle
#   scripts/slurm-single-node.sh stop    stop the daemons
#   scripts/slurm-single-node.sh status  sinfo
#
# Works without systemd: munged runs as the munge user; slurmctld and slurmd run as root with
# ProctrackType=proctrack/linuxproc and TaskPlugin=task/none (no cgroups), state, spool, logs and
# pid files under $SLURM_SCRATCH (default /var/tmp/oac2-slurm). One partition `debug` holding
# this node with all its CPUs.
set -euo pipefail
cmd=${1:-start}
SCRATCH=${SLURM_SCRATCH:-/var/tmp/oac2-slurm}
CONF=/etc/slurm/slurm.conf

install_packages() {
    if command -v slurmctld >/dev/null && command -v slurmd >/dev/null &&
        command -v sbatch >/dev/null && command -v munged >/dev/null; then
        return
    fi
    echo "installing slurmctld slurmd slurm-client munge (Debian packages)" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >&2
    apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge >&2
}

start_munge() {
    if pgrep -x munged >/dev/null; then return; fi
    mkdir -p /etc/munge /run/munge /var/lib/munge /var/log/munge
    if [[ ! -s /etc/munge/munge.key ]]; then
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
    chown munge:munge /etc/munge /etc/munge/munge.key /run/munge /var/lib/munge /var/log/munge
    chmod 400 /etc/munge/munge.key
    chmod 700 /etc/munge
    su -s /bin/sh munge -c /usr/sbin/munged
}

write_config() {
    local host cpus mem
    host=$(hostname)
    cpus=$(nproc)
    # RealMemory in MB, a little below what the machine has.
    mem=$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)
    mkdir -p /etc/slurm "$SCRATCH"/{state,spool,log}
    cat >"$CONF" <<EOF
# Written by oac2's scripts/slurm-single-node.sh: a one-node test cluster.
ClusterName=oac2test
SlurmctldHost=$host
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SchedulerType=sched/backfill
MpiDefault=none
StateSaveLocation=$SCRATCH/state
SlurmdSpoolDir=$SCRATCH/spool
SlurmctldPidFile=$SCRATCH/slurmctld.pid
SlurmdPidFile=$SCRATCH/slurmd.pid
SlurmctldLogFile=$SCRATCH/log/slurmctld.log
SlurmdLogFile=$SCRATCH/log/slurmd.log
JobCompType=jobcomp/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
KillWait=30
MinJobAge=60
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
}

wait_idle() {
    for _ in $(seq 1 60); do
        if sinfo -h -o '%T' 2>/dev/null | grep -qx 'idle'; then
            sinfo >&2
            return 0
        fi
        sleep 1
    done
    echo "slurm did not become idle; logs in $SCRATCH/log" >&2
    sinfo >&2 || true
    tail -n 20 "$SCRATCH"/log/*.log >&2 || true
    return 1
}

case $cmd in
start)
    if [[ $(id -u) -ne 0 ]]; then
        echo "needs root (installs packages and starts daemons)" >&2
        exit 1
    fi
    install_packages
    start_munge
    write_config
    pgrep -x slurmctld >/dev/null || slurmctld
    pgrep -x slurmd >/dev/null || slurmd
    wait_idle
    ;;
stop)
    pkill -x slurmd || true
    pkill -x slurmctld || true
    ;;
status)
    sinfo
    ;;
*)
    echo "usage: $0 start|stop|status" >&2
    exit 2
    ;;
esac
