#!/usr/bin/env bash
# Item 3's ratio in interleaved rounds: per round and per binary, the peer bed (10,000 grains,
# 4,000 timed steps) and then its 10 × 10 tiling (1,000,000 grains, 1,000 timed steps, which
# hold two or more of their rebuilds), so that each ratio compares two runs minutes apart.
#
# usage: scripts/bench_size_rounds.sh OUTFILE THREADS ROUNDS BINARY...
#
# Appends one line per run to OUTFILE: time, threads, round, binary, then bench's JSON; prints
# per binary each round's ratio (million / 10,000 in particle-steps/s) and their median.
set -euo pipefail
OUT=$1; THREADS=$2; ROUNDS=$3; shift 3
for r in $(seq 1 "$ROUNDS"); do
  for b in "$@"; do
    for args in "--tiles 1 --warmup 1000 --steps 4000" "--tiles 10 --warmup 400 --steps 1000"; do
      # shellcheck disable=SC2086
      j=$("$b" bench --threads "$THREADS" --json $args)
      echo "$(date -u +%H:%M:%S) t$THREADS r$r $b $j" >> "$OUT"
    done
  done
done
python3 - "$OUT" "$THREADS" <<'PY'
import json, statistics, sys
runs = {}
for line in open(sys.argv[1]):
    t, th, r, b, js = line.split(" ", 4)
    if th != "t" + sys.argv[2]:
        continue
    d = json.loads(js)
    runs.setdefault(b, {}).setdefault(r, {})[d["particles"]] = d["particle_steps_per_second"]
for b, rounds in runs.items():
    ratios = [x[1_000_000] / x[10_000] for x in rounds.values() if len(x) == 2]
    print(b, "ratios", " ".join(f"{q:.3f}" for q in ratios),
          "median", f"{statistics.median(ratios):.3f}" if ratios else "-")
PY
