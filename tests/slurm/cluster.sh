#!/usr/bin/env bash
# A throw-away one-node Slurm cluster on this machine, every file of it under one folder.
#
#   tests/slurm/cluster.sh start DIR    install slurm-wlm + munge if missing, start munged, slurmctld
#                                       and slurmd with their state, logs and pid files under DIR;
#                                       returns once the node is idle. Clients then need
#                                       `export SLURM_CONF=DIR/slurm.conf` (or `source DIR/env.sh`).
#   tests/slurm/cluster.sh stop DIR     stop exactly the daemons that `start DIR` started (by their
#                                       pid files in DIR); safe to call twice or after a failed start.
#   tests/slurm/cluster.sh logs DIR     print the daemons' logs.
#
# Nothing system-wide is configured or started: munged runs on its own key and socket in DIR, and
# slurm.conf points Slurm at that socket (AuthInfo=socket=...). No cgroups (proctrack/linuxproc,
# task/none), so it works as root in a container without systemd. No slurmdbd: finished jobs are
# recorded by jobcomp/filetxt in DIR/jobcomp.log (one line per job), which is what tests check
# instead of sacct. Ports are picked free at start (override: SLURMCTLD_PORT, SLURMD_PORT).
set -euo pipefail

usage() { echo "usage: $0 start|stop|logs DIR" >&2; exit 2; }
[ $# -eq 2 ] || usage
cmd=$1
mkdir -p "$2"
DIR=$(cd "$2" && pwd)
CONF=$DIR/slurm.conf
START_TIMEOUT=${SLURM_START_TIMEOUT:-60}

log() { echo "[slurm-cluster] $*" >&2; }

as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
  log "error: need root (or sudo) to run: $*"; return 1; fi; }

install_if_missing() {
  local missing=0 c
  for c in slurmctld slurmd srun sinfo scontrol munged munge; do
    command -v "$c" >/dev/null 2>&1 || PATH=$PATH:/usr/sbin:/sbin command -v "$c" >/dev/null 2>&1 || missing=1
  done
  [ "$missing" -eq 0 ] && return 0
  log "installing slurm-wlm and munge with apt-get (one-off)"
  local apt=(env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends slurm-wlm munge)
  # policy-rc.d (if the image has one) keeps the packages' own services from starting; we start ours.
  if ! as_root "${apt[@]}" >"$DIR/apt.log" 2>&1; then
    log "install failed; running apt-get update and retrying"
    as_root env DEBIAN_FRONTEND=noninteractive apt-get update -q >>"$DIR/apt.log" 2>&1
    as_root "${apt[@]}" >>"$DIR/apt.log" 2>&1 || { tail -n 30 "$DIR/apt.log" >&2; log "error: apt-get install failed"; return 1; }
  fi
}

free_port() {  # a TCP port nothing listens on right now
  python3 - <<'EOF'
import socket
s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()
EOF
}

print_logs() {
  local f
  for f in "$DIR"/log/munged.log "$DIR"/log/slurmctld.log "$DIR"/log/slurmd.log; do
    [ -f "$f" ] || continue
    echo "===== $f (last 60 lines) =====" >&2
    tail -n 60 "$f" >&2
  done
}

# stop_pid NAME PIDFILE: TERM the process in PIDFILE if it is still NAME, wait, then KILL.
stop_pid() {
  local name=$1 pidfile=$2 pid i
  [ -f "$pidfile" ] || return 0
  pid=$(cat "$pidfile" 2>/dev/null || true)
  if alive "$name" "$pidfile"; then
    kill -TERM "$pid" 2>/dev/null || true
    for i in $(seq 1 100); do [ -d /proc/"$pid" ] || break; sleep 0.1; done
    if [ -d /proc/"$pid" ]; then log "$name ($pid) ignored SIGTERM; killing it"; kill -KILL "$pid" 2>/dev/null || true; fi
    log "stopped $name ($pid)"
  fi
  rm -f "$pidfile"
}

alive() { local pid; pid=$(cat "$2" 2>/dev/null || true); [[ "$pid" =~ ^[0-9]+$ ]] && [ "$(cat /proc/"$pid"/comm 2>/dev/null)" = "$1" ]; }

descendants() {  # the pids of every process below $1
  ps -e -o pid=,ppid= | awk -v root="$1" '{ parent[$1] = $2 }
    END { for (p in parent) { q = parent[p]; while (q > 1) { if (q == root) { print p; break } q = parent[q] } } }'
}

stop() {
  # jobs first (an interrupted test may leave some), then slurmd, the controller, munged
  if alive slurmctld "$DIR/run/slurmctld.pid" && [ -f "$CONF" ]; then
    local jobs i
    jobs=$(SLURM_CONF=$CONF timeout 10 squeue -h -o %A 2>/dev/null || true)
    if [ -n "$jobs" ]; then
      log "cancelling jobs still in the cluster: $(echo $jobs)"
      # shellcheck disable=SC2086
      SLURM_CONF=$CONF timeout 10 scancel $jobs 2>/dev/null || true
      for i in $(seq 1 30); do
        [ -z "$(SLURM_CONF=$CONF timeout 10 squeue -h -o %A 2>/dev/null || true)" ] && break
        sleep 0.5
      done
    fi
  fi
  stop_pid slurmd "$DIR/run/slurmd.pid"
  # job steps that outlived slurmd: slurmstepd inherits SLURM_CONF from the slurmd this script started
  local p
  for p in $(pgrep -x slurmstepd || true); do
    if grep -qzx "SLURM_CONF=$CONF" /proc/"$p"/environ 2>/dev/null; then
      log "killing job step $p ($(tr '\0' ' ' </proc/"$p"/cmdline 2>/dev/null)) and its processes"
      # shellcheck disable=SC2046
      kill -KILL $(descendants "$p") "$p" 2>/dev/null || true
    fi
  done
  stop_pid slurmctld "$DIR/run/slurmctld.pid"
  stop_pid munged "$DIR/run/munged.pid"
}

write_conf() {
  local node cpus mem_total mem ctld_port slurmd_port
  node=$(hostname -s)
  cpus=$(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc)
  mem_total=$(free -m | awk '/^Mem:/ {print $2}')
  mem=$(( mem_total - (mem_total / 10 > 1024 ? mem_total / 10 : 1024) ))  # leave 10% (>= 1 GiB) to the OS
  ctld_port=${SLURMCTLD_PORT:-$(free_port)}
  slurmd_port=${SLURMD_PORT:-$(free_port)}
  [ "$ctld_port" != "$slurmd_port" ] || slurmd_port=$((ctld_port + 1))
  cat >"$CONF" <<EOF
# written by tests/slurm/cluster.sh: a one-node test cluster under $DIR
ClusterName=paperlib-test
SlurmctldHost=$node(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$DIR/run/munge.socket
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool/%n
SlurmctldPidFile=$DIR/run/slurmctld.pid
SlurmdPidFile=$DIR/run/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
MailProg=/bin/true
# no cgroups: processes are tracked through /proc, tasks are not bound or confined
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
MpiDefault=none
SwitchType=switch/none
# each run asks for --cpus-per-task and --mem: schedule CPUs and memory as consumable resources
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
SchedulerType=sched/backfill
# no slurmdbd: a line per finished job in the job-completion log
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$DIR/jobcomp.log
ReturnToService=2
DefMemPerCPU=1024
# the node comes up right away and a finished job frees its CPU quickly
SlurmdTimeout=60
InactiveLimit=0
KillWait=5
MinJobAge=60
NodeName=$node NodeAddr=127.0.0.1 NodeHostname=$node CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=test Nodes=$node Default=YES MaxTime=INFINITE State=UP
EOF
  cat >"$DIR/env.sh" <<EOF
export SLURM_CONF=$CONF
EOF
}

node_state() { SLURM_CONF=$CONF sinfo -h -N -o '%t' 2>/dev/null | head -n 1 || true; }

start() {
  install_if_missing
  export PATH=$PATH:/usr/sbin:/sbin
  # a start on a folder whose daemons still run: stop them first, so every pid file is ours
  stop 2>/dev/null || true
  # munged wants the socket's folder and every folder above it searchable by all, and the key private
  chmod 755 "$DIR"
  local up=$DIR
  while up=$(dirname "$up"); [ "$up" != / ]; do
    [ "$(( 0$(stat -c %a "$up") & 01 ))" -ne 0 ] ||
      { log "error: munged needs $up searchable by all (chmod o+x), or a DIR elsewhere"; exit 1; }
  done
  mkdir -p "$DIR"/{run,log,state} "$DIR/spool/$(hostname -s)"
  chmod 755 "$DIR/run" "$DIR/log"
  rm -f "$DIR/run/munge.socket" "$DIR/run/munge.socket.lock"
  if [ ! -s "$DIR/munge.key" ]; then
    if command -v mungekey >/dev/null 2>&1; then
      mungekey --create --keyfile="$DIR/munge.key"
    else
      dd if=/dev/urandom of="$DIR/munge.key" bs=1 count=1024 status=none
    fi
  fi
  chmod 600 "$DIR/munge.key"
  write_conf
  export SLURM_CONF=$CONF

  if ! munged --key-file="$DIR/munge.key" --socket="$DIR/run/munge.socket" --pid-file="$DIR/run/munged.pid" \
         --log-file="$DIR/log/munged.log" --seed-file="$DIR/state/munged.seed"; then
    fail "munged did not start"
  fi
  munge -n -S "$DIR/run/munge.socket" | unmunge -S "$DIR/run/munge.socket" >/dev/null || fail "munge round trip failed"
  # -i: ignore any old state; both daemons fork and write their pid files (SlurmctldPidFile, SlurmdPidFile)
  slurmctld -i -f "$CONF" || fail "slurmctld did not start"
  slurmd -f "$CONF" || fail "slurmd did not start"

  local t0=$SECONDS st=""
  while :; do
    st=$(node_state)
    case "$st" in idle) break ;; esac
    if [ $((SECONDS - t0)) -ge "$START_TIMEOUT" ]; then
      SLURM_CONF=$CONF sinfo -N -l >&2 || true
      SLURM_CONF=$CONF scontrol show node >&2 || true
      fail "the node is not idle after ${START_TIMEOUT}s (state: '${st:-no answer}')"
    fi
    sleep 0.5
  done
  log "cluster up in $DIR: node $(hostname -s) idle, $(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc) CPUs; export SLURM_CONF=$CONF"
}

fail() {
  log "error: $*"
  print_logs
  stop
  exit 1
}

case "$cmd" in
  start) start ;;
  stop) stop ;;
  logs) print_logs ;;
  *) usage ;;
esac
