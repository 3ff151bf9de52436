#!/bin/bash
unset PYTHONDONTWRITEBYTECODE
PY=/work/venv-int/bin/python
O=$OUT
A=/tmp/treeA; N=/tmp/treeN
stamp() { echo "$1 $(date -u +%H:%M:%S) $(cut -d' ' -f1-3 /proc/loadavg)"; }
stamp start
for T in $A $N; do t=$(basename $T)
  (cd $T && KELVINNET_CACHE_DIR=/tmp/cache-$t PYTHONPATH=$T/src nice -n 5 $PY -m benchmarks.three_d --sizes 20 --out $O/three_d2-$t > $O/three_d2-$t.txt 2>&1); stamp three_d2-$t
done
(cd $N && KELVINNET_MALLOPT=0 KELVINNET_CACHE_DIR=/tmp/cache-treeN PYTHONPATH=$N/src nice -n 5 $PY -m benchmarks.memory --sizes 500 --modes response --out $O/memory2-treeN-nomallopt > $O/memory2-treeN-nomallopt.txt 2>&1); stamp memory2-N0
for T in $A $N; do t=$(basename $T)
  (cd $T && KELVINNET_CACHE_DIR=/tmp/cache-$t PYTHONPATH=$T/src nice -n 5 $PY -m benchmarks.memory --sizes 500 --modes response --out $O/memory2-$t > $O/memory2-$t.txt 2>&1); stamp memory2-$t
done
stamp end
