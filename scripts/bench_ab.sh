#!/usr/bin/env bash
# Interleaved A/B(/C…) of grainbreak binaries on the peer benchmark, 1 and 2 threads.
#
# usage: scripts/bench_ab.sh REPEATS STEPS BINARY...
#   e.g. scripts/bench_ab.sh 2 4000 /tmp/gb_before target/release/grainbreak
#
# Per repeat and thread count, each binary runs `bench --json --threads T --steps STEPS
# --warmup 1000` in turn; one line per run: binary, threads, repeat, particle-steps/s, platen
# force (the same to the last bit when a change leaves results unchanged), and the stage
# seconds (integrate, neighbours, pair forces, walls + gather). JSON files go to $AB_OUT
# (default: a new temporary folder).
set -euo pipefail
reps=$1 steps=$2
shift 2
out=${AB_OUT:-$(mktemp -d)}
for r in $(seq "$reps"); do
  for t in 1 2; do
    for bin in "$@"; do
      n=$(basename "$bin")
      f="$out/$n-t$t-r$r.json"
      "$bin" bench --threads "$t" --steps "$steps" --warmup 1000 --json > "$f"
      python3 - "$f" "$n" "$t" "$r" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print(sys.argv[2], "t" + sys.argv[3], "r" + sys.argv[4], "%.4g" % d["particle_steps_per_second"],
      repr(d["platen_force_n"]), " ".join("%.2f" % v for v in d["stage_seconds"]))
PY
    done
  done
done
