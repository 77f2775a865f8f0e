#!/bin/bash
# Two processes run the drum stand-in's onset detector on a fresh numba cache, the second
# started 1.0-6.4 s after the first; prints both exit codes per pair (139 = segfault).
#   bash docs/results/librosa-race/race.sh with_lock|without_lock
script=docs/results/librosa-race/$1.py
for i in $(seq 1 10); do
  d=$(mktemp -d)
  delay=$(python3 -c "print(1.0 + ($i - 1) * 0.6)")
  for p in a b; do
    ( if [ $p = b ]; then sleep "$delay"; fi
      NUMBA_CACHE_DIR=$d OMP_NUM_THREADS=1 .venv/bin/python "$script" > "$d/$p.log" 2>&1
      echo "rc $?" >> "$d/$p.log" ) 2>/dev/null &
  done
  wait
  echo "pair $i, second started $delay s later: $(tail -qn 1 "$d"/?.log | tr '\n' ' ')"
  rm -rf "$d"
done
