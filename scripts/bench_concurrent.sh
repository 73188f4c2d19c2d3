#!/usr/bin/env bash
# How much one engine slows down when the other vCPU runs the same job at the same time.
#
# usage: scripts/bench_concurrent.sh [REPEATS=5] [STEPS=10000] [WARM=1000] [OUTDIR=bench-concurrent]
#
# Per repeat, in this order, on the peer problem (../shared/peers): the vCPUs' cache-line round
# trip (scripts/pingpong.c); grainbreak 1 thread alone on vCPU 0; two independent 1-thread
# grainbreak runs at once, one pinned to each vCPU; grainbreak 2 threads; then the same three for
# LIGGGHTS (1 rank alone, two 1-rank runs at once, 2 MPI ranks). Two independent runs share
# nothing but the machine (caches, memory, the host's placement of the vCPUs), so their slowdown
# against the run alone is the most a 2-thread step of the same code could gain on this host at
# that minute; a 2-thread speed-up below it is the cost of the engine's parallel scheme.
# Output: OUTDIR/runs.csv (repeat, engine, mode, vcpu, wall_s, roundtrip_ns) and a summary on stdout.
set -euo pipefail
REPEATS=${1:-5}; STEPS=${2:-10000}; WARM=${3:-1000}; OUT=${4:-bench-concurrent}
ROOT=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
GB=${GRAINBREAK:-$ROOT/target/release/grainbreak}
PEERS=${PEERS_DIR:-$ROOT/../shared/peers}
command -v liggghts >/dev/null || { echo "liggghts not found (apt-get install -y liggghts openmpi-bin)" >&2; exit 1; }
mkdir -p "$OUT"; OUT=$(cd "$OUT" && pwd)
cc -O2 -pthread "$ROOT/scripts/pingpong.c" -o "$OUT/pingpong"

# Two private copies of the peer folder: the LIGGGHTS deck writes into its folder.
for c in 0 1; do
  rm -rf "$OUT/peers$c"; cp -r "$PEERS/." "$OUT/peers$c"
  "$OUT/peers$c/liggghts/run.sh" 1 10 10 "$OUT/peers$c/setup.log"   # writes top.stl
done

gb() {   # gb CPU THREADS LOG
  taskset -c "$1" "$GB" bench --json --threads "$2" --steps "$STEPS" --warmup "$WARM" > "$3"
}
lg() {   # lg CPU LOG (one rank, pinned)
  (cd "$OUT/peers$1/liggghts" && taskset -c "$1" liggghts -in in.bench -log "$2" \
     -var nsteps "$STEPS" -var nwarm "$WARM" > "${2%.log}.screen" 2>&1)
}
lg2() {  # lg2 LOG (two ranks)
  "$OUT/peers0/liggghts/run.sh" 2 "$STEPS" "$WARM" "$1"
}

echo "repeat,engine,mode,vcpu,log,roundtrip_ns" > "$OUT/list.csv"
rec() { echo "$1,$2,$3,$4,$5,$RT" >> "$OUT/list.csv"; }
for r in $(seq 1 "$REPEATS"); do
  RT=$("$OUT/pingpong" | sed -E 's/.*: ([0-9]+) ns/\1/')
  L=$OUT/gb_r${r}_alone.json; gb 0 1 "$L"; rec "$r" grainbreak alone 0 "$L"
  L0=$OUT/gb_r${r}_pair0.json; L1=$OUT/gb_r${r}_pair1.json
  gb 0 1 "$L0" & gb 1 1 "$L1"; wait
  rec "$r" grainbreak pair 0 "$L0"; rec "$r" grainbreak pair 1 "$L1"
  L=$OUT/gb_r${r}_2t.json; gb 0,1 2 "$L"; rec "$r" grainbreak two 01 "$L"
  L=$OUT/lg_r${r}_alone.log; lg 0 "$L"; rec "$r" liggghts alone 0 "$L"
  L0=$OUT/lg_r${r}_pair0.log; L1=$OUT/lg_r${r}_pair1.log
  lg 0 "$L0" & lg 1 "$L1"; wait
  rec "$r" liggghts pair 0 "$L0"; rec "$r" liggghts pair 1 "$L1"
  L=$OUT/lg_r${r}_2r.log; lg2 "$L"; rec "$r" liggghts two 01 "$L"
  echo "repeat $r done (round trip $RT ns)"
done

python3 - "$OUT" <<'PY'
import csv, json, re, statistics as st, sys
out = sys.argv[1]
rows = []
for r in csv.DictReader(open(f"{out}/list.csv")):
    if r["engine"] == "grainbreak":
        wall = json.load(open(r["log"]))["wall_seconds"]
    else:
        wall = float(re.findall(r"Loop time of ([\d.eE+-]+)", open(r["log"]).read())[-1])
    rows.append(dict(r, wall_s=wall))
with open(f"{out}/runs.csv", "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=["repeat", "engine", "mode", "vcpu", "wall_s", "roundtrip_ns"])
    w.writeheader()
    for r in rows:
        w.writerow({k: r[k] for k in w.fieldnames})
print("| engine | repeat | round trip, ns | alone, s | pair (vCPU 0 / 1), s | pair slowdown | 2-thread/rank speed-up | speed-up the pair allows |")
print("|---|---|---|---|---|---|---|---|")
summ = {}
for eng in ("grainbreak", "liggghts"):
    for rep in sorted({int(r["repeat"]) for r in rows}):
        g = {(r["mode"], r["vcpu"]): r for r in rows if r["engine"] == eng and int(r["repeat"]) == rep}
        a, p0, p1, two = (g[k]["wall_s"] for k in (("alone", "0"), ("pair", "0"), ("pair", "1"), ("two", "01")))
        slow = max(p0, p1) / a          # the slower of the two, as a 2-thread step waits for it
        allow, sp = 2 * a / max(p0, p1), a / two   # two halves that share nothing; the engine's
        summ.setdefault(eng, []).append((slow, sp, allow))
        print(f"| {eng} | {rep} | {g[('alone','0')]['roundtrip_ns']} | {a:.3f} | {p0:.3f} / {p1:.3f} | {slow:.3f} | {sp:.3f} | {allow:.3f} |")
for eng, v in summ.items():
    med = [st.median(x[i] for x in v) for i in range(3)]
    print(f"{eng}: median pair slowdown {med[0]:.3f}, median 2-thread/rank speed-up {med[1]:.3f}, "
          f"median speed-up the pair allows {med[2]:.3f}")
PY
