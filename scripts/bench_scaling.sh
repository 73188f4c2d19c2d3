#!/usr/bin/env bash
# Scaling and polydispersity benchmarks of grainbreak (issue 5 items 3 and 4), one thread count.
#
# usage: scripts/bench_scaling.sh OUTDIR [THREADS=1] [POLY_PACKING]
#
# Runs `grainbreak bench` on the peer bed tiled 1 × 1, 3 × 3 and 10 × 10 (10,000, 90,000 and
# 1,000,000 grains; warm-up long enough for the tile seams to settle, and timed runs long
# enough to hold their share of the Verlet rebuilds, two or more), under /usr/bin/time -v
# for the peak memory, then (when POLY_PACKING is given, e.g. the packing_initial.csv of
# `grainbreak run examples/bench_polydisperse.toml`) the polydisperse sample beside a fresh
# monodisperse run. One JSON object per run in OUTDIR/*.json, the time -v output in *.time.
set -euo pipefail
OUT=$1; THREADS=${2:-1}; POLY=${3:-}
GB=${GRAINBREAK:-$(git -C "$(dirname "$0")" rev-parse --show-toplevel)/target/release/grainbreak}
mkdir -p "$OUT"
run() { # NAME ARGS...
  local name=$1; shift
  /usr/bin/time -v "$GB" bench --threads "$THREADS" --json "$@" > "$OUT/$name.json" 2> "$OUT/$name.time"
  echo "$name: $(cat "$OUT/$name.json")"
}
run tiles1 --tiles 1 --warmup 1000 --steps 4000
run tiles3 --tiles 3 --warmup 1000 --steps 2000
run tiles10 --tiles 10 --warmup 400 --steps 1000
if [ -n "$POLY" ]; then
  run mono --tiles 1 --warmup 1000 --steps 4000
  run poly --packing "$POLY" --warmup 1000 --steps 4000
fi
python3 - "$OUT" <<'PY'
import json, re, sys, glob, os
out = sys.argv[1]
rows = []
for f in sorted(glob.glob(os.path.join(out, "*.json"))):
    d = json.load(open(f))
    t = open(f[:-5] + ".time").read()
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", t).group(1)) * 1024
    rows.append((os.path.basename(f)[:-5], d, rss))
base = next((d["particle_steps_per_second"] for n, d, _ in rows if n == "tiles1"), None)
print("| run | grains | diameters, mm | particle-steps/s | relative | contact-steps/s | contacts/particle | rebuilds | peak RSS | per particle |")
print("|---|---|---|---|---|---|---|---|---|---|")
for n, d, rss in rows:
    rel = d["particle_steps_per_second"] / base if base else float("nan")
    dr = d["diameter_range_m"]
    print(f"| {n} | {d['particles']:,} | {dr[0]*1e3:.3f}–{dr[1]*1e3:.3f} | {d['particle_steps_per_second']:.3e} | {rel:.2f} | "
          f"{d['contact_steps_per_second']:.3e} | {d['contacts_per_particle']:.2f} | {d['rebuilds']} | "
          f"{rss/2**20:.1f} MiB | {rss/d['particles']:.0f} B |")
PY
