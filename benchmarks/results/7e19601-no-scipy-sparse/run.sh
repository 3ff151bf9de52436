#!/bin/bash
unset PYTHONDONTWRITEBYTECODE
cd /work/main
PY=/work/venv-int/bin/python
O=/work/bench8
stamp() { echo "$1 $(date -u +%H:%M:%S) $(cut -d' ' -f1-3 /proc/loadavg)"; }
stamp start
nice -n 5 $PY -m benchmarks.first_solve /tmp/treeA /tmp/treeG --runs 5 --out $O/first_solve.json > $O/first_solve.md 2>&1; stamp first_solve
nice -n 5 $PY -m benchmarks.first_solve /tmp/treeA /tmp/treeG --runs 9 --warm-only > $O/first_solve_warm.md 2>&1; stamp warm
nice -n 5 $PY -m benchmarks.first_solve --paper-check /tmp/treeA /tmp/treeG > $O/paper_check.txt 2>&1; stamp paper
nice -n 5 $PY -m benchmarks.compare /tmp/treeA /tmp/treeG --out $O/compare --rounds 3 > $O/compare.txt 2>&1; stamp compare
nice -n 5 $PY -m benchmarks.floor --trees /tmp/treeA,/tmp/treeG --rounds 3 > $O/floor.md 2>&1; stamp floor
nice -n 5 $PY benchmarks/results/4987adc-native/schur_path.py /tmp/treeA /tmp/treeG > $O/schur_path.txt 2>&1; stamp schur
rm -rf /tmp/cp-G; KELVINNET_CACHE_DIR=/tmp/cp-G PYTHONPATH=/tmp/treeG/src nice -n 5 $PY -m benchmarks.compile_profile --top 40 > $O/compile_profile.txt 2>&1; stamp profile
(cd /tmp/treeG && KELVINNET_CACHE_DIR=/tmp/cache-treeG PYTHONPATH=/tmp/treeG/src nice -n 5 $PY -m benchmarks.stepper > $O/stepper.txt 2>&1); stamp stepper
(cd /tmp/treeG && PYTHONPATH=/tmp/treeG/src KELVINNET_CACHE_DIR=/tmp/cache-treeG nice -n 5 $PY -m benchmarks.memory --sizes 500 --modes response --out $O/memory > $O/memory.txt 2>&1); stamp memory
