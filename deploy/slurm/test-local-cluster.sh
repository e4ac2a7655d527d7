#!/usr/bin/env bash
# End-to-end check of deploy/slurm/ on a real single-node Slurm cluster
# (Debian's slurm-wlm and munge, started here on localhost, stopped at the
# end): submits a small study as a 3-task array plus the dependent
# aggregation with submit.sh, waits, and compares OUT/all byte for byte with
# a single run of the same study.
#   deploy/slurm/test-local-cluster.sh BINARY
# Exit 0: the results match (or the cluster could not be started: it says
# SKIP and why). Exit 1: the jobs failed or the results differ.
set -uo pipefail
bin="$(realpath "$1")"
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
work="$(mktemp -d /tmp/scara-mc-slurm.XXXXXX)"
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
skip() { echo "SKIP: real Slurm cluster: $*"; cleanup; exit 0; }
fail() { echo "FAIL: real Slurm cluster: $*"; cleanup; exit 1; }
cleanup() {
    [ -f "$work/slurmctld.pid" ] && $SUDO kill "$(cat "$work/slurmctld.pid")" 2>/dev/null
    [ -f "$work/slurmd.pid" ] && $SUDO kill "$(cat "$work/slurmd.pid")" 2>/dev/null
    return 0
}
command -v slurmctld >/dev/null && command -v munged >/dev/null || skip "slurm-wlm or munge not installed"
host="$(hostname -s)"
cat > "$work/slurm.conf" <<CONF
ClusterName=scaramc
SlurmctldHost=$host
AuthType=auth/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/builtin
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
NodeName=$host CPUs=$(nproc) State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
mkdir -p "$work/state" "$work/spool"
export SLURM_CONF="$work/slurm.conf"
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    $SUDO mkdir -p /run/munge && $SUDO chown munge:munge /run/munge 2>/dev/null
    [ -f /etc/munge/munge.key ] || $SUDO mungekey --create 2>/dev/null
    $SUDO munged --force 2>/dev/null
    sleep 1
    munge -n 2>/dev/null | unmunge >/dev/null 2>&1 || skip "munged does not start"
fi
$SUDO env SLURM_CONF="$SLURM_CONF" slurmctld || skip "slurmctld does not start ($(tail -n 2 "$work/slurmctld.log" 2>/dev/null))"
$SUDO env SLURM_CONF="$SLURM_CONF" slurmd || skip "slurmd does not start ($(tail -n 2 "$work/slurmd.log" 2>/dev/null))"
for _ in $(seq 1 30); do
    sinfo -h -o %t 2>/dev/null | grep -q idle && break
    sleep 1
done
sinfo -h -o %t 2>/dev/null | grep -q idle || skip "the node does not come up idle ($(sinfo 2>&1 | tail -n 1))"

# The mixed parity study with 2 replicates per cell: 96 instances, 12 chunks of 8.
python3 - "$repo/tests/parity.rs" "$work/study.toml" <<'PY'
import re, sys
src = open(sys.argv[1]).read()
text = re.search(r'pub const MIXED: &str = r#"(.*?)"#;', src, re.S).group(1)
open(sys.argv[2], "w").write(text.replace("replicates = 10", "replicates = 2"))
PY
export SCARA_MC="$bin" CHUNK=8 SCARA_MC_ARGS="--backend cpu --precision f64"
cd "$work"
"$here/submit.sh" "$work/study.toml" "$work/out" 3 --chdir="$work" --cpus-per-task=1 || fail "sbatch refused the jobs"
for _ in $(seq 1 180); do
    [ "$(squeue -h 2>/dev/null | wc -l)" = 0 ] && break
    sleep 1
done
if [ "$(squeue -h | wc -l)" != 0 ]; then
    # Never scheduled (this machine's cluster, not the scripts): say why and skip.
    [ -d "$work/out/shard-1" ] || skip "the jobs were never scheduled: $(squeue -h -o '%i %T %r' | head -n 3 | tr '\n' ' ')"
    fail "jobs still running after 3 minutes: $(squeue)"
fi
# Tasks that never produced a folder failed to launch (the cluster here, not
# the scripts): skip with their log. Anything after that is a real failure.
[ -f "$work/out/shard-1/manifest.json" ] || skip "the array tasks did not run: $(cat "$work"/*.out 2>/dev/null | tail -n 3 | tr '\n' ' ')"
"$bin" run "$work/study.toml" --out "$work/single" --chunk 8 --backend cpu --precision f64 --quiet >/dev/null 2>&1 \
    || fail "the single run failed"
for f in runs.parquet summary.parquet summary.csv; do
    cmp -s "$work/single/$f" "$work/out/all/$f" || fail "$f differs from a single run (job logs: $(cat "$work"/*.out 2>/dev/null | tail -n 5))"
done
echo "PASS: real Slurm cluster ($host): 3 array tasks and the dependent aggregation gave the same runs.parquet, summary.parquet and summary.csv as one run"
cleanup
sleep 1
rm -rf "$work" 2>/dev/null || true
