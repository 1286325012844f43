#!/usr/bin/env bash
# The algorithm comparison as a Slurm array: task I runs shard I of N of the same sweep.
#
#   cargo build --release -p bess-trainer        # on a node that shares the checkout
#   N=15; jid=$(sbatch --parsable --array=0-$((N - 1)) --export=ALL,SHARDS=$N scripts/cluster/sweep.slurm)
#   sbatch --dependency=afterok:$jid --export=ALL,MERGE=1 scripts/cluster/sweep.slurm
#
# Every task computes the same plan from the same arguments (SWEEP_ARGS_FILE, by default
# paper-sweep.args beside this script) and writes only its own pieces under
# $OUT/comparison/<algorithm>/seed<k>/; --resume skips pieces a preempted task finished. The
# last job (MERGE=1) checks that every piece is there and writes $OUT/comparison/sweep.json;
# then `trainer report` on $OUT. Run from the repository's root (the trainer finds data/ there).
#SBATCH --job-name=bess-sweep
#SBATCH --cpus-per-task=1
#SBATCH --mem=2G
#SBATCH --time=01:00:00
#SBATCH --output=bess-sweep-%A_%a.out
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=${BESS_ROOT:-$(cd "$here/../.." && pwd)}
trainer=${TRAINER:-$root/target/release/trainer}
args_file=${SWEEP_ARGS_FILE:-$here/paper-sweep.args}
out=${OUT:-$root/policies}
# shellcheck disable=SC2046 # the arguments file is a list of words
set -- $(cat "$args_file")
# One thread per task: the figures (and the weights, bit for bit) are those of one core.
export RAYON_NUM_THREADS=1
if [ "${MERGE:-0}" = 1 ]; then
  exec "$trainer" sweep "$@" --out "$out" --merge
fi
exec "$trainer" sweep "$@" --out "$out" --shard "${SLURM_ARRAY_TASK_ID:?not in a Slurm array}/${SHARDS:?set SHARDS to the array size}" --resume
