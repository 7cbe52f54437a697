#!/usr/bin/env bash
# A single-node Slurm on this machine (Debian's slurm-wlm and munge), and a toy grid through
# `harness run --executor slurm` on it, one of whose jobs is cancelled (scancel) mid-run: its run
# must resume on the next job from its checkpoint. Needs root (it installs packages and starts the
# daemons); every daemon it starts is stopped by its PID at the end. `make test-slurm` runs it.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PY:-$ROOT/.venv/bin/python}
WORK=$(mktemp -d /tmp/slurm-test.XXXXXX)
chmod 755 "$WORK"  # munged runs as munge
PIDS=()
stop() {
    for pid in "${PIDS[@]}"; do kill "$pid" 2>/dev/null || true; done
    sleep 1
    for pid in "${PIDS[@]}"; do kill -9 "$pid" 2>/dev/null || true; done
}
trap stop EXIT

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge
fi

# munge: a key of our own, its socket in $WORK
mkdir -p "$WORK/munge" "$WORK/spool/ctld" "$WORK/spool/d" "$WORK/log"
dd if=/dev/urandom bs=1 count=1024 of="$WORK/munge/munge.key" status=none
chown -R munge:munge "$WORK/munge" && chmod 700 "$WORK/munge" && chmod 400 "$WORK/munge/munge.key"
MUNGE_SOCKET="$WORK/munge/munge.socket"
sudo_munge() { runuser -u munge -- "$@"; }
sudo_munge munged --key-file "$WORK/munge/munge.key" --socket "$MUNGE_SOCKET" --pid-file "$WORK/munge/munged.pid" \
    --log-file "$WORK/munge/munged.log" --seed-file "$WORK/munge/seed" --force
sleep 0.5
PIDS+=("$(cat "$WORK/munge/munged.pid")")

HOST=$(hostname -s)
read -r CPUS MEM < <(slurmd -C | awk '{for(i=1;i<=NF;i++){split($i,a,"="); v[a[1]]=a[2]}} END{print v["CPUs"], v["RealMemory"]}')
cat > "$WORK/slurm.conf" <<CONF
ClusterName=harness-test
SlurmctldHost=$HOST(127.0.0.1)
SlurmUser=root
SlurmctldPort=6817
SlurmdPort=6818
AuthType=auth/munge
AuthInfo=socket=$MUNGE_SOCKET
StateSaveLocation=$WORK/spool/ctld
SlurmdSpoolDir=$WORK/spool/d
SlurmctldPidFile=$WORK/slurmctld.pid
SlurmdPidFile=$WORK/slurmd.pid
SlurmctldLogFile=$WORK/log/slurmctld.log
SlurmdLogFile=$WORK/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$WORK/slurm.conf"
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
sleep 2
PIDS+=("$(cat "$WORK/slurmctld.pid")" "$(cat "$WORK/slurmd.pid")")
for _ in $(seq 60); do
    sinfo -h -o %T 2>/dev/null | grep -q idle && break
    sleep 1
done
sinfo

# The toy grid: two paced runs (tests/plugin_algos.py), 2 jobs of 1 core each; the first job is
# cancelled once a run is past its first checkpoint, and adapt() gives the grid another.
cd "$WORK"
export HARNESS_PLUGINS=plugin_algos PYTHONPATH="$ROOT/tests"
export DASK_JOBQUEUE__SLURM__SCHEDULER_OPTIONS='{"host": "127.0.0.1"}'
export DASK_JOBQUEUE__SLURM__LOG_DIRECTORY="$WORK/log"
"$PY" -m harness.cli run --algos paced --set paced.pause=1.0 --steps 3000 --eval-every 500 --envs point \
    --eval-episodes 2 --seeds 2 --out "$WORK/out" --executor slurm --slurm-partition debug --slurm-cores 1 \
    --slurm-jobs 2 --slurm-walltime 00:10:00 > "$WORK/harness.out" 2>&1 &
DRIVER=$!
PIDS+=("$DRIVER")
RUN="$WORK/out/point/paced@pause=1.0/seed0"
for _ in $(seq 240); do
    steps=$("$PY" -c "import json,sys; print(json.load(open(sys.argv[1])).get('checkpoint_steps', 0))" "$RUN/status.json" 2>/dev/null || echo 0)
    [ "$steps" -ge 500 ] && break
    sleep 0.5
done
JOB=$(squeue -h -o %i | head -1)
echo "scancel $JOB (seed0 is past its checkpoint at $steps samples)"
squeue
scancel "$JOB"
wait "$DRIVER" && rc=0 || rc=$?
cat "$WORK/harness.out"
grep -h "resumed from its checkpoint" "$WORK"/out/point/*/seed*/run.log || true
"$PY" -m harness.cli status "$WORK/out"
echo "jobs, from slurmctld's log:"
grep -E "sched: Allocate JobId|REQUEST_KILL_JOB|_job_complete: JobId=[0-9]+ (done|WTERMSIG)" "$WORK/log/slurmctld.log" \
    | sed -E 's/^\[[^]]*\] //' || true
[ "$rc" -eq 0 ] || { echo "FAIL: harness exited $rc"; exit 1; }
grep -q "resumed from its checkpoint" "$WORK"/out/point/*/seed*/run.log || { echo "FAIL: no run resumed"; exit 1; }
grep -q "died" "$WORK/harness.out" || { echo "FAIL: the terminal did not say a worker died"; exit 1; }
for seed in 0 1; do
    steps=$(cut -d, -f5 "$WORK/out/point/paced@pause=1.0/seed$seed/eval.csv" | tail -n +2 | tr '\n' ' ')
    [ "$steps" = "0 500 1000 1500 2000 2500 3000 " ] || { echo "FAIL: seed$seed eval.csv steps: $steps"; exit 1; }
done
echo "test-slurm: OK"
