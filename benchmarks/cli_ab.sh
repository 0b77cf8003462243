#!/bin/bash
# Interleaved A/B of two camfit trees on two commands: `camfit calibrate` on the 13 shipped pairs and `camfit fit`
# on PROBLEM (a `camfit synth stereo-rig --poses 3` PROBLEM.json), each cold (an empty cache) then warm, ROUNDS
# times. Usage: benchmarks/cli_ab.sh TREE_A TREE_B PROBLEM [ROUNDS]; prints one line per tree and round.
A=$1; B=$2; PROBLEM=$(realpath "$3"); ROUNDS=${4:-3}
CORNERS=$(realpath "$(dirname "$0")/../camfit/data/opencv_stereo_9x6/corners_9x6_subpix.npz")
WORK=$(mktemp -d)
TIMEFORMAT="%R"
run() { { time env PYTHONPATH="$1" python -c "from camfit.cli.main import entry; entry()" "${@:2}" >/dev/null 2>&1; } 2>&1; }
for r in $(seq "$ROUNDS"); do
  for t in A B; do
    src=${!t}
    export CAMFIT_CACHE_DIR=$WORK/cal_$t$r
    cc=$(run "$src" calibrate --corners "$CORNERS" --no-figures -o "$WORK/out_$t")
    cw=$(run "$src" calibrate --corners "$CORNERS" --no-figures -o "$WORK/out_$t")
    export CAMFIT_CACHE_DIR=$WORK/fit_$t$r
    fc=$(run "$src" fit "$PROBLEM" -o "$WORK/fit_$t.json")
    fw=$(run "$src" fit "$PROBLEM" -o "$WORK/fit_$t.json")
    echo "$t round $r: calibrate cold $cc warm $cw | fit cold $fc warm $fw"
  done
done
rm -rf "$WORK"
