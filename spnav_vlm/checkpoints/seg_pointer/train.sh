#!/bin/bash
# The seg-pointer's six training stages in one go, from random weights, two torch threads each
# (the commands of README.md's "Training" section, with --threads 2 throughout).
#
#   bash spnav_vlm/checkpoints/seg_pointer/train.sh D R
#
# D: the data root of README.md's "Data" section (D/train, D/val, D/train200, D/train200b, each
# with its views/). R: where the stages go (R/s1 ... R/s6; R/all: the joined history and curve).
# Resumable: a finished stage leaves R/sN.done and is skipped; an interrupted one resumes from
# R/sN/state.pt when the same command runs again. R/times.txt gets each stage's wall time.
set -euo pipefail
D=${1:?usage: train.sh DATA_ROOT RUNS_ROOT}
R=${2:?usage: train.sh DATA_ROOT RUNS_ROOT}
PY=${PYTHON:-python}
P="$PY -m spnav_vlm.pointer_seg_train"
T="$P --train $D/train --val $D/val --crop 64 --threads 2 --eval-views 48"
mkdir -p "$R"
stage() {
  local name=$1
  shift
  [ -e "$R/$name.done" ] && return 0
  local t0
  t0=$(date +%s)
  "$@"
  echo "$name $(($(date +%s) - t0)) s" >>"$R/times.txt"
  touch "$R/$name.done"
}
date -u >>"$R/times.txt"
stage s1 $T --eval-qa 100 --out $R/s1 --batch 8 --steps 1200 --lr 2e-3 --eval-every 150 --seed 0 --max-minutes 70
stage s2 $T --eval-qa 100 --out $R/s2 --init $R/s1/best --batch 16 --steps 1200 --lr 1.5e-3 --eval-every 300 --seed 1 --max-minutes 32
stage s3 $T --eval-qa 100 --out $R/s3 --init $R/s2/best --batch 16 --steps 2000 --lr 1e-3 --eval-every 500 --seed 2 --max-minutes 18
stage s4 $T --eval-qa 200 --out $R/s4 --init $R/s3/best --batch 16 --steps 6000 --lr 1e-3 --eval-every 1000 --seed 3 --max-minutes 60
stage s5 $P --train $D/train200 --val $D/val --crop 64 --threads 2 --eval-qa 200 --eval-views 48 \
  --out $R/s5 --init $R/s4/best --batch 16 --steps 12000 --lr 1e-3 --eval-every 2000 --seed 4 --max-minutes 48
stage s5x $P --out $R/s5 --export-last
stage s6 $P --train $D/train200 $D/train200b --val $D/val --crop 64 --threads 2 --eval-qa 200 --eval-views 48 \
  --out $R/s6 --init $R/s5/last --batch 16 --steps 7000 --lr 7e-4 --eval-every 1000 --seed 5 --max-minutes 30
date -u >>"$R/times.txt"
$P --out $R/all --combine $R/s1 $R/s2 $R/s3 $R/s4 $R/s5 $R/s6 \
  --reference spnav_vlm/checkpoints/seg_pointer/metrics.json
