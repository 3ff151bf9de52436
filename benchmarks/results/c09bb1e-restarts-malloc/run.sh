#!/bin/bash
# A = f82cbd3 (the tree this session started from), N = the tree measured
unset PYTHONDONTWRITEBYTECODE
cd $REPO
PY=/work/venv-int/bin/python
O=$OUT
A=/tmp/treeA; N=/tmp/treeN
stamp() { echo "$1 $(date -u +%H:%M:%S) $(cut -d' ' -f1-3 /proc/loadavg)"; }
stamp start
nice -n 5 $PY -m benchmarks.floor --trees $A,$N --rounds 3 --markdown $O/floor-run1.md > $O/floor-run1.log 2>&1; stamp floor1
nice -n 5 $PY -m benchmarks.floor --trees $A,$N --rounds 3 --markdown $O/floor-run2.md > $O/floor-run2.log 2>&1; stamp floor2
nice -n 5 $PY -m benchmarks.first_solve --paper-check $A $N > $O/paper_check.txt 2>&1; stamp paper
nice -n 5 $PY -m benchmarks.compare $A $N --out $O/compare --rounds 3 > $O/compare.txt 2>&1; stamp compare
nice -n 5 $PY benchmarks/results/4987adc-native/schur_path.py $A $N > $O/schur_path.txt 2>&1; stamp schur
nice -n 5 $PY -m benchmarks.first_solve $A $N --runs 5 --out $O/first_solve.json > $O/first_solve.md 2>&1; stamp first_solve
nice -n 5 $PY -m benchmarks.first_solve $A $N --runs 9 --warm-only > $O/first_solve_warm.md 2>&1; stamp warm
for T in $A $N; do t=$(basename $T)
  (cd $T && KELVINNET_CACHE_DIR=/tmp/cache-$t PYTHONPATH=$T/src nice -n 5 $PY -m benchmarks.stepper > $O/stepper-$t.txt 2>&1); stamp stepper-$t
done
for T in $A $N; do t=$(basename $T)
  (cd $T && KELVINNET_CACHE_DIR=/tmp/cache-$t PYTHONPATH=$T/src nice -n 5 $PY -m benchmarks.three_d --sizes 20 --out $O/three_d-$t > $O/three_d-$t.txt 2>&1); stamp three_d-$t
done
for T in $A $N; do t=$(basename $T)
  (cd $T && KELVINNET_CACHE_DIR=/tmp/cache-$t PYTHONPATH=$T/src nice -n 5 $PY -m benchmarks.memory --sizes 500 --modes response --out $O/memory-$t > $O/memory-$t.txt 2>&1); stamp memory-$t
done
stamp end
