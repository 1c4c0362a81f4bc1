#!/bin/bash
# Runs the Slurm example for real on this machine: stands up a single-node
# Slurm from Debian's packages (slurm-wlm, munge), submits a campaign with
# examples/slurm/submit.sh (job array + afterok merge), waits, prints the
# job states and checks that the merged table is byte-identical (sha256) to
# an unsharded `quadapt sweep` of the same campaign. Exits non-zero on any
# failure; the daemons it started are stopped at exit, whatever happens.
#   sudo examples/slurm/run-local.sh [CAMPAIGN] [SHARDS]
#   examples/slurm/run-local.sh examples/campaigns/mc-1000.toml 4
# Needs root (apt-get, munged, slurmctld and slurmd run as root here) and a
# Debian-like system; installs the packages only when missing. Idempotent:
# each run starts from an empty state directory, and daemons left by an
# earlier run that was killed (found by their pid files there) are stopped
# first. Nothing outside that directory and the results is written, apart
# from the packages: the configuration is a private slurm.conf (SLURM_CONF)
# and a private munge key and socket, not /etc/slurm or /etc/munge.
# Settings (environment):
#   QUADAPT_BIN               the quadapt binary (default: cargo build --release)
#   QUADAPT_SLURM_DIR         state: config, sockets, spool, daemon logs (/tmp/quadapt-slurm)
#   QUADAPT_SLURM_OUT         results: parts, merged and unsharded tables, job logs
#                             (target/slurm-local; emptied at each run)
#   QUADAPT_SLURM_TIMEOUT_S   how long the jobs may take in all (600)
#   QUADAPT_SLURMCTLD_PORT / QUADAPT_SLURMD_PORT   (6817 / 6818)
#   QUADAPT_CPUS_PER_TASK     CPUs per shard, as for submit.sh (default: Slurm's, one)
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
campaign="${1:-examples/campaigns/mc-1000.toml}"
shards="${2:-4}"
state="${QUADAPT_SLURM_DIR:-/tmp/quadapt-slurm}"
out="${QUADAPT_SLURM_OUT:-$root/target/slurm-local}"
timeout_s="${QUADAPT_SLURM_TIMEOUT_S:-600}"
ctld_port="${QUADAPT_SLURMCTLD_PORT:-6817}"
slurmd_port="${QUADAPT_SLURMD_PORT:-6818}"

started=$(date +%s.%N)
since() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }
say() { echo "== $* [$(since "$started") s]"; }
fail() { echo "run-local.sh: $*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || fail "run as root (apt-get and the Slurm daemons need it)"
[ -r "$campaign" ] || fail "no campaign file $campaign"

# --- packages -------------------------------------------------------------
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null \
  || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
  say "installing slurm-wlm and munge (Debian packages)"
  t=$(date +%s.%N)
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
  echo "apt install took $(since "$t") s"
fi
slurmd -V

# --- the binary -----------------------------------------------------------
if [ -z "${QUADAPT_BIN:-}" ]; then
  say "cargo build --release --bin quadapt (a no-op when up to date)"
  t=$(date +%s.%N)
  cargo build --release --bin quadapt
  echo "build took $(since "$t") s"
  QUADAPT_BIN="$root/target/release/quadapt"
fi
[ -x "$QUADAPT_BIN" ] || fail "QUADAPT_BIN=$QUADAPT_BIN is not an executable"

# --- daemons of an earlier run --------------------------------------------
# Stop a daemon of ours by its pid file, only if that pid still runs the
# program it was started as.
stop_pidfile() { # FILE NAME
  local pid
  [ -f "$1" ] || return 0
  pid="$(cat "$1")"
  if [ -n "$pid" ] && [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$2" ]; then
    kill -TERM "$pid" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$pid" 2>/dev/null || true
  fi
  rm -f "$1"
}
# What the daemons left running: step daemons and job processes of this
# cluster, known by the private SLURM_CONF in the environment they were
# started with (jobs carry a SLURM_JOB_ID too; this script's own commands
# do not).
stop_jobs() {
  local f pid
  { grep -lzx "SLURM_CONF=$state/slurm.conf" /proc/[0-9]*/environ 2>/dev/null || true; } | while read -r f; do
    pid="${f#/proc/}"
    pid="${pid%/environ}"
    if [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = slurmstepd ] || grep -qz '^SLURM_JOB_ID=' "$f" 2>/dev/null; then
      kill -KILL "$pid" 2>/dev/null || true
    fi
  done
}
stop_all() {
  stop_jobs
  stop_pidfile "$state/slurmd.pid" slurmd
  stop_pidfile "$state/slurmctld.pid" slurmctld
  stop_pidfile "$state/munged.pid" munged
  stop_jobs
}
stop_all

# --- teardown at exit -----------------------------------------------------
teardown() {
  local rc=$?
  trap - EXIT INT TERM
  if [ -f "$state/slurmctld.pid" ] && [ -n "${array_job:-}" ]; then
    scancel "$array_job" "${merge_job:-}" 2>/dev/null || true
    sleep 1
  fi
  stop_all
  echo "== daemons stopped (exit $rc) [$(since "$started") s]"
  exit "$rc"
}
trap teardown EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# --- state directory, munge -----------------------------------------------
say "munged and a private key in $state"
# Only a directory this script made (it holds the marker) is emptied.
fresh_dir() { # DIR
  if [ -e "$1" ] && [ ! -f "$1/.quadapt-slurm" ] && [ -n "$(ls -A "$1" 2>/dev/null)" ]; then
    fail "$1 exists and was not made by run-local.sh: choose another directory"
  fi
  rm -rf "$1"
  mkdir -p "$1"
  touch "$1/.quadapt-slurm"
}
fresh_dir "$state"
mkdir -p "$state/munge" "$state/ctld" "$state/spool"
# munged wants its socket directory searchable by all (clients reach it); the
# key itself is readable by root only.
chmod 755 "$state" "$state/munge"
dd if=/dev/urandom of="$state/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$state/munge/munge.key"
socket="$state/munge/munge.socket"
munged --foreground --key-file="$state/munge/munge.key" --socket="$socket" \
  --pid-file="$state/munge/munged.pid.own" --log-file="$state/munged.log" \
  --seed-file="$state/munge/munged.seed" >>"$state/munged.log" 2>&1 &
echo $! >"$state/munged.pid"
for _ in $(seq 50); do [ -S "$socket" ] && break; sleep 0.1; done
munge -n -S "$socket" | unmunge -S "$socket" >/dev/null \
  || { cat "$state/munged.log" >&2; fail "munge does not work"; }

# --- slurm.conf from the node's real CPUs and memory ------------------------
node_line="$(slurmd -C | grep '^NodeName=')"
node="${node_line#NodeName=}"
node="${node%% *}"
echo "this node: $node_line"
export SLURM_CONF="$state/slurm.conf"
cat >"$SLURM_CONF" <<EOF
# Written by examples/slurm/run-local.sh: one node, no accounting daemon.
ClusterName=quadapt-local
SlurmctldHost=$node(127.0.0.1)
SlurmUser=root
SlurmdUser=root
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$socket
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/spool
SlurmctldPidFile=$state/slurmctld.pid.own
SlurmdPidFile=$state/slurmd.pid.own
SlurmctldLogFile=$state/slurmctld.log
SlurmdLogFile=$state/slurmd.log
# No cgroups (a container may have none to give): processes tracked by
# parentage, tasks pinned to their CPUs by sched_setaffinity.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/affinity
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
# Without slurmdbd, sacct has nothing: a completion record per job instead.
JobCompType=jobcomp/filetxt
JobCompLoc=$state/jobcomp.txt
# Finished jobs stay visible to scontrol/squeue for an hour.
MinJobAge=3600
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
$node_line NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=local Nodes=$node Default=YES MaxTime=INFINITE State=UP
EOF

# --- slurmctld, slurmd ------------------------------------------------------
say "slurmctld and slurmd (ports $ctld_port, $slurmd_port)"
for port in "$ctld_port" "$slurmd_port"; do
  if (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then
    fail "port $port is taken (another Slurm?): set QUADAPT_SLURMCTLD_PORT / QUADAPT_SLURMD_PORT"
  fi
done
slurmctld -D -i >"$state/slurmctld.stderr" 2>&1 &
echo $! >"$state/slurmctld.pid"
slurmd -D >"$state/slurmd.stderr" 2>&1 &
echo $! >"$state/slurmd.pid"
node_state=""
for _ in $(seq 300); do
  node_state="$(sinfo -h -N -n "$node" -o %T 2>/dev/null || true)"
  [ "$node_state" = idle ] && break
  for d in slurmctld slurmd; do
    kill -0 "$(cat "$state/$d.pid")" 2>/dev/null \
      || { tail -20 "$state/$d.log" >&2; fail "$d exited"; }
  done
  sleep 0.2
done
if [ "$node_state" != idle ]; then
  scontrol show node "$node" >&2 || true
  tail -20 "$state/slurmctld.log" "$state/slurmd.log" >&2
  fail "node $node is '${node_state:-unknown}', not idle, after 60 s"
fi
sinfo

# --- the campaign: array + merge --------------------------------------------
mkdir -p "$state/bin"
ln -sf "$QUADAPT_BIN" "$state/bin/quadapt"
export PATH="$state/bin:$PATH"
fresh_dir "$out"
say "submitting $campaign in $shards shards"
t_jobs=$(date +%s.%N)
ids="$(examples/slurm/submit.sh "$campaign" "$shards" "$out/slurm")" || fail "submit.sh refused"
read -r array_job merge_job <<<"$ids"
[ -n "${merge_job:-}" ] || fail "submit.sh gave no job ids"

job_state() { # JOBID: the state of a job (of every task, for an array)
  scontrol show job "$1" -o 2>/dev/null | grep -o 'JobState=[A-Z_]*' | cut -d= -f2 | sort | uniq -c | xargs
}
merge_state=""
deadline=$(($(date +%s) + timeout_s))
while :; do
  merge_state="$(scontrol show job "$merge_job" -o 2>/dev/null | grep -o 'JobState=[A-Z_]*' | cut -d= -f2 || true)"
  case "$merge_state" in
    PENDING | RUNNING | CONFIGURING | COMPLETING | SUSPENDED | "") ;;
    *) break ;;
  esac
  # A task pending for a reason that waiting does not clear fails the run now.
  hopeless="$(scontrol show job "$array_job" -o 2>/dev/null \
    | grep -o 'Reason=\(PartitionConfig\|PartitionNodeLimit\|PartitionTimeLimit\|BadConstraints\|ReqNodeNotAvail[^ ]*\)' | head -1 || true)"
  if [ -n "$hopeless" ]; then
    echo "the array cannot start: $hopeless" >&2
    break
  fi
  if [ "$(date +%s)" -ge "$deadline" ]; then
    echo "timed out after $timeout_s s" >&2
    break
  fi
  sleep 0.5
done
jobs_s="$(since "$t_jobs")"
say "jobs done: array $array_job ($(job_state "$array_job")), merge $merge_job ($merge_state) in $jobs_s s"

# --- job states ---------------------------------------------------------------
if sacct -n -j "$array_job" >/dev/null 2>&1; then
  sacct -j "$array_job,$merge_job" --format=JobID,JobName%22,State,ExitCode,Elapsed,AllocCPUS
else
  echo "(no accounting storage, so no sacct: slurmctld's view and the completion records)"
  squeue -t all -j "$array_job,$merge_job" -o '%.10i %.22j %.10T %.8M %.5C %R'
  scontrol show job "$array_job" -o | tr ' ' '\n' | grep -E '^(JobId|ArrayTaskId|JobName|JobState|Reason|ExitCode|RunTime|NumCPUs)=' \
    | paste -sd' ' | sed 's/ JobId=/\nJobId=/g'
  scontrol show job "$merge_job" -o | tr ' ' '\n' | grep -E '^(JobId|JobName|JobState|Reason|Dependency|ExitCode|RunTime|NumCPUs)=' | paste -sd' '
  if [ -f "$state/jobcomp.txt" ]; then
    echo "jobcomp records:"
    sed 's/ \(GroupId\|Partition\|TimeLimit\|NodeList\|NodeCnt\|ProcCnt\|WorkDir\|ReservationName\|Tres\|Account\|QOS\|WcKey\|Cluster\|SubmitTime\|EligibleTime\|DerivedExitCode\|ExitCode\)=[^ ]*//g' "$state/jobcomp.txt"
  fi
fi
echo "job logs:"
for f in "$out"/slurm/*.out; do [ -f "$f" ] && sed "s|^|  $(basename "$f"): |" "$f"; done
if [ "$merge_state" != COMPLETED ]; then
  tail -20 "$state/slurmctld.log" >&2
  fail "the merge job is '$merge_state', not COMPLETED"
fi

# --- the unsharded table and the check ----------------------------------------
say "unsharded quadapt sweep of the same campaign"
t=$(date +%s.%N)
quadapt sweep "$campaign" --out "$out/unsharded.csv"
echo "unsharded sweep took $(since "$t") s"
merged_sha="$(sha256sum <"$out/slurm/campaign.csv" | cut -d' ' -f1)"
whole_sha="$(sha256sum <"$out/unsharded.csv" | cut -d' ' -f1)"
echo "sha256 merged    $merged_sha  $out/slurm/campaign.csv ($(($(wc -l <"$out/slurm/campaign.csv") - 2)) runs)"
echo "sha256 unsharded $whole_sha  $out/unsharded.csv"
if ! cmp "$out/slurm/campaign.csv" "$out/unsharded.csv"; then
  fail "the merged table differs from the unsharded one"
fi
say "OK: $shards Slurm shards merged = unsharded, byte for byte"
