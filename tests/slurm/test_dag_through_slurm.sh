#!/usr/bin/env bash
# The tiny DAG through a real (one-node, throw-away) Slurm cluster, checked against the same DAG run
# locally:
#   1. a failing job (PAPERLIB_DEVICE=bogus for one run only) fails its target and nothing else: make
#      exits non-zero, that run leaves no executed notebook, a run beside it completes, the node stays up;
#   2. `make -j J all PROFILE=tiny LAUNCH=slurm`: every run is a Slurm job (one COMPLETED job named
#      paperlib-tiny per executed notebook in the job-completion log, no other job);
#   3. the same DAG locally; no Slurm job is added;
#   4. both builds hold equal eval.csv tables (frame, episode_return) and the same figure files.
# Prints the wall time of both DAGs. The cluster is always stopped (also on failure or Ctrl-C).
#
# Environment: JOBS (make -j, default 2); DAG_GOALS (default all; e.g. DAG_GOALS=figure-4.2 for a
# quicker check on part of the DAG); KEEP_TMP=1 keeps the temporary folder (kept anyway on failure);
# SLURM_TEST_TMP (parent of the temporary folder, default ${TMPDIR:-/tmp}).
set -euo pipefail

HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
cd "$ROOT"
# an outer make's flags and variables (make test-slurm LAUNCH=...), or an outer Slurm job's
# variables, must not leak into what this test runs
unset MAKEFLAGS MFLAGS MAKELEVEL MAKEOVERRIDES PROFILE BUILD LAUNCH SRUN_EXTRA SLURM_ARGS
for v in $(compgen -e | grep '^SLURM_' || true); do unset "$v"; done
PROFILE=tiny
JOBS=${JOBS:-2}
read -r -a GOALS <<<"${DAG_GOALS:-all}"
if [ "${GOALS[*]}" = all ]; then whole=--whole; else whole=; fi
NAME=paperlib-$PROFILE

TMP=$(mktemp -d "${SLURM_TEST_TMP:-${TMPDIR:-/tmp}}/paperlib-slurm-test.XXXXXX")
chmod 755 "$TMP"  # munged wants its socket's folders searchable by all
CLUSTER=$TMP/cluster
status=1

cleanup() {
  trap - EXIT INT TERM
  "$HERE/cluster.sh" stop "$CLUSTER" || true
  if [ "$status" -eq 0 ] && [ "${KEEP_TMP:-0}" != 1 ]; then
    rm -rf "$TMP"
  else
    echo "temporary folder kept: $TMP (cluster logs in $CLUSTER/log, make output in $TMP/*.make.log)" >&2
  fi
}
trap cleanup EXIT
trap 'echo "interrupted" >&2; exit 130' INT
trap 'echo "terminated" >&2; exit 143' TERM

step() { echo; echo "=== $*"; }
die() { echo "FAIL: $*" >&2; exit 1; }
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }
# make, output in $TMP/NAME.make.log (tail shown when it fails); --quit-on-interrupt: one Ctrl-C ends
# the running jobs instead of srun's status report
run_make() {
  local log=$TMP/$1.make.log; shift
  make --no-print-directory "$@" >"$log" 2>&1
}
show_tail() { echo "--- last lines of $1:" >&2; tail -n 60 "$1" >&2; }

step "environment (.venv) ready, outside the timings"
make --no-print-directory venv >"$TMP/venv.make.log" 2>&1 || { show_tail "$TMP/venv.make.log"; die "make venv failed"; }
check() { python3 "$HERE/check.py" "$@"; }

step "one-node Slurm cluster in $CLUSTER"
"$HERE/cluster.sh" start "$CLUSTER"
export SLURM_CONF=$CLUSTER/slurm.conf
sinfo

step "a failing job fails its target and nothing else"
FAIL=$TMP/fail
# a second pretraining run of the DAG, to run beside the failing one
make --no-print-directory PROFILE=$PROFILE BUILD="$FAIL" "$FAIL/$PROFILE/dag.mk" >/dev/null
other=$(sed -n 's/^\.PHONY: pretrain-//p' "$FAIL/$PROFILE/dag.mk" | grep -vx walker | head -n 1)
[ -n "$other" ] || die "no pretraining run besides walker in the tiny DAG"
bad_run=$FAIL/$PROFILE/pretrain/walker/seed0
# only the walker job gets a device that does not exist (torch fails on it): a target-specific
# variable in a second makefile (override: SRUN_EXTRA is also set on the command line)
cat >"$TMP/fail.mk" <<EOF
$bad_run/pretrain.ipynb: override SRUN_EXTRA += --export=ALL,PAPERLIB_DEVICE=bogus
EOF
rc=0
run_make fail -k -j 2 -f Makefile -f "$TMP/fail.mk" PROFILE=$PROFILE BUILD="$FAIL" LAUNCH=slurm \
  SRUN_EXTRA=--quit-on-interrupt pretrain-walker "pretrain-$other" || rc=$?
[ "$rc" -ne 0 ] || { show_tail "$TMP/fail.make.log"; die "make succeeded although the walker job failed"; }
[ ! -e "$bad_run/pretrain.ipynb" ] || die "the failed run left $bad_run/pretrain.ipynb"
[ -z "$(find "$bad_run" -name '*.tmp.ipynb')" ] || die "the failed run left a temporary notebook"
grep -q bogus "$TMP/fail.make.log" || { show_tail "$TMP/fail.make.log"; die "make's output does not name the failure"; }
[ -e "$FAIL/$PROFILE/pretrain/$other/seed0/pretrain.ipynb" ] ||
  { show_tail "$TMP/fail.make.log"; die "the $other run beside the failing one did not complete"; }
check jobs --name "$NAME" --expect-completed 1 --expect-failed 1
check maxid >"$TMP/jobid.fail"
state=$(sinfo -h -N -o %t)
[ "$state" = idle ] || die "the node is '$state' after the failed job, not idle"
echo "ok: make exit $rc, walker target absent (log names 'bogus'), $other target done, node $state"

step "the tiny DAG through Slurm (make -j $JOBS ${GOALS[*]}, LAUNCH=slurm)"
t0=$(now)
run_make slurm -j "$JOBS" "${GOALS[@]}" PROFILE=$PROFILE BUILD="$TMP/slurm" LAUNCH=slurm SRUN_EXTRA=--quit-on-interrupt ||
  { show_tail "$TMP/slurm.make.log"; die "the DAG through Slurm failed"; }
t_slurm=$(secs "$t0" "$(now)")
n=$(check notebooks $whole "$TMP/slurm" $PROFILE)
echo "done in ${t_slurm}s: $n executed notebooks"
check jobs --name "$NAME" --after "$(cat "$TMP/jobid.fail")" --expect-completed "$n" --expect-failed 0
check maxid >"$TMP/jobid.slurm"
[ -z "$(squeue -h)" ] || die "jobs still queued: $(squeue -h)"

step "the tiny DAG locally (make -j $JOBS ${GOALS[*]})"
t0=$(now)
run_make local -j "$JOBS" "${GOALS[@]}" PROFILE=$PROFILE BUILD="$TMP/local" LAUNCH= ||
  { show_tail "$TMP/local.make.log"; die "the local DAG failed"; }
t_local=$(secs "$t0" "$(now)")
check samedag "$TMP/local" "$TMP/slurm" $PROFILE
n_local=$(check notebooks $whole "$TMP/local" $PROFILE)
echo "done in ${t_local}s: $n_local executed notebooks"
[ "$n_local" = "$n" ] || die "$n_local notebooks locally, $n through Slurm"
# nothing of the local run went through Slurm
[ "$(cat "$TMP/jobid.slurm")" = "$(check maxid)" ] || die "the local DAG submitted Slurm jobs"

step "outputs equal between the two builds"
check compare "$TMP/local" "$TMP/slurm" $PROFILE

step "a stop reaches a run through Slurm: SIGTERM to make's process group, a checkpoint, and make continues it"
# figure 4.3's tiny run (1500 frames: its first episode ends inside it, at frame 1000), made again here
stop_run=$TMP/slurm/$PROFILE/finetune/walker_run/same/pretrain1000/frames1500/seed0
rm -rf "$stop_run"
setsid make --no-print-directory PROFILE=$PROFILE BUILD="$TMP/slurm" LAUNCH=slurm SRUN_EXTRA=--quit-on-interrupt \
  "$stop_run/finetune.ipynb" >"$TMP/stop.make.log" 2>&1 &
make_pid=$!
for _ in $(seq 600); do grep -qs '/1500' "$stop_run/finetune.ipynb.log" && break; sleep 0.2; done
grep -qs '/1500' "$stop_run/finetune.ipynb.log" || { show_tail "$TMP/stop.make.log"; die "the run never started training"; }
kill -TERM -- -"$make_pid"
rc=0; wait "$make_pid" || rc=$?
[ "$rc" -ne 0 ] || die "make exited 0 although it was stopped"
grep -q "stopped by SIGTERM.*checkpoint at frame 1000" "$TMP/stop.make.log" ||
  { show_tail "$TMP/stop.make.log"; die "make's output does not say where the run stopped"; }
[ -e "$stop_run/checkpoints/ckpt_000001000.pt" ] || die "no checkpoint at frame 1000"
run_make resume PROFILE=$PROFILE BUILD="$TMP/slurm" LAUNCH=slurm SRUN_EXTRA=--quit-on-interrupt "$stop_run/finetune.ipynb" ||
  { show_tail "$TMP/resume.make.log"; die "the same make did not continue the stopped run"; }
grep -q "resuming from .*(frame 1000)" "$stop_run/finetune.ipynb.log" || die "the run did not resume from frame 1000"
echo "ok: stopped at its checkpoint at frame 1000 (make exit $rc), then continued from it through Slurm"

status=0
step "PASS"
echo "wall time, tiny DAG (${GOALS[*]}), make -j $JOBS, $n runs: slurm ${t_slurm}s, local ${t_local}s ($(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc) CPUs)"
