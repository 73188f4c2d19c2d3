#!/usr/bin/env bash
# Side-by-side, interleaved speed benchmark: grainbreak vs LIGGGHTS on the shared
# oedometer problem (../shared/peers, see PEERS.md there).
#
# usage: scripts/bench_peers.sh [REPEATS=5] [STEPS=10000] [WARM=1000] [OUTDIR=bench-results]
#        scripts/bench_peers.sh --summarize OUTDIR     # rebuild runs.csv + summary.md from OUTDIR's logs
#
# env:   GRAINBREAK  grainbreak binary (default: <repo>/target/release/grainbreak)
#        PEERS_DIR   peer problem folder (default: <repo>/../shared/peers); copied to a temp dir
#
# Per repeat r, in this order: LIGGGHTS 1 rank, grainbreak 1 thread, LIGGGHTS 2 ranks,
# grainbreak 2 threads (interleaved, so drifts of the shared host hit both engines alike).
# LIGGGHTS: timed region = the `Loop time` of its second (timed) run, parsed as in
# peers/summarize.py. grainbreak: `grainbreak bench --json --threads N --steps STEPS
# --warmup WARM`, one JSON object on stdout. cpu_check.sh runs at the start and the end.
# Before every 2-thread/2-rank run, scripts/pingpong.c (built with cc, when there is one)
# measures the cache-line round trip between the two vCPUs: about 100 ns when they share an
# L3, 330-500 ns when the host has put them on core complexes that share none, which it
# changes from one minute to the next and which a grainbreak 2-thread step is sensitive to
# (docs/performance.md, section 1-2). The summary splits the 2-thread figures by it.
# Output in OUTDIR: raw logs, progress.txt, runs.csv, roundtrip.csv, summary.md.
set -euo pipefail

ORIG_PWD=$PWD
SCRIPT_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
ROOT=$(git -C "$SCRIPT_DIR" rev-parse --show-toplevel 2>/dev/null || (cd "$SCRIPT_DIR/.." && pwd))

abspath() { case "$1" in /*) printf '%s\n' "$1" ;; *) printf '%s\n' "$ORIG_PWD/$1" ;; esac; }

# ---------------------------------------------------------------- summarizer (python3)
summarize() {   # summarize OUTDIR: writes OUTDIR/runs.csv and OUTDIR/summary.md
  python3 - "$1" <<'PY'
import glob, json, os, re, statistics, sys

out = sys.argv[1]
REQ = ("particles", "steps", "threads", "wall_seconds", "particle_steps_per_second",
       "contacts_per_particle", "platen_force_n")
rows, problems = [], []

def parse_liggghts(path):
    """Same logic as peers/summarize.py: the segment between BENCH_TIMED_START/END,
    its Loop time line, contacts = mean cnavg of the thermo rows, force = last f_top[3]."""
    txt = open(path, errors="replace").read()
    if "BENCH_TIMED_END" not in txt:
        raise ValueError("no BENCH_TIMED_END (run did not finish)")
    seg = txt.split("BENCH_TIMED_START", 1)[1].split("BENCH_TIMED_END", 1)[0]
    lt = re.search(r"Loop time of ([\d.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", seg)
    if not lt:
        raise ValueError("no Loop time line in the timed run")
    wall, procs, steps, n = float(lt.group(1)), int(lt.group(2)), int(lt.group(3)), int(lt.group(4))
    th = [l.split() for l in seg.splitlines() if re.match(r"^\s*\d+\s+%d\s" % n, l)]
    if not th:
        raise ValueError("no thermo rows in the timed run")
    cn = [float(t[3]) for t in th]
    return dict(threads=procs, particles=n, steps=steps, wall=wall, pst=n * steps / wall,
                contacts=sum(cn) / len(cn), force=float(th[-1][4]))

def parse_grainbreak(path):
    txt = open(path, errors="replace").read()
    obj = None
    try:
        obj = json.loads(txt)
    except ValueError:
        for line in reversed(txt.splitlines()):      # tolerate extra lines: last JSON line wins
            line = line.strip()
            if line.startswith("{"):
                try:
                    obj = json.loads(line); break
                except ValueError:
                    pass
    if not isinstance(obj, dict):
        raise ValueError("no JSON object on stdout")
    miss = [k for k in REQ if k not in obj]
    if miss:
        raise ValueError("JSON lacks " + ", ".join(miss))
    r = dict(threads=int(obj["threads"]), particles=int(obj["particles"]), steps=int(obj["steps"]),
             wall=float(obj["wall_seconds"]), pst=float(obj["particle_steps_per_second"]),
             contacts=float(obj["contacts_per_particle"]), force=float(obj["platen_force_n"]))
    recomputed = r["particles"] * r["steps"] / r["wall"] if r["wall"] > 0 else float("nan")
    if not abs(recomputed - r["pst"]) <= 0.01 * r["pst"]:
        problems.append(f"{os.path.basename(path)}: particle_steps_per_second {r['pst']:.4g} "
                        f"!= particles*steps/wall_seconds {recomputed:.4g}")
    return r

for path in sorted(glob.glob(os.path.join(out, "*_rep*.*"))):
    base = os.path.basename(path)
    m = re.fullmatch(r"liggghts_np(\d+)_rep(\d+)\.log", base) or \
        re.fullmatch(r"grainbreak_t(\d+)_rep(\d+)\.json", base)
    if not m:
        continue
    eng = "liggghts" if base.startswith("liggghts") else "grainbreak"
    want_t, rep = int(m.group(1)), int(m.group(2))
    try:
        r = (parse_liggghts if eng == "liggghts" else parse_grainbreak)(path)
    except (OSError, ValueError, IndexError) as e:
        problems.append(f"{base}: skipped ({e})")
        continue
    if r["threads"] != want_t:
        problems.append(f"{base}: reports {r['threads']} threads/ranks, asked for {want_t}")
    r.update(engine=eng, want_threads=want_t, repeat=rep)
    rows.append(r)

rows.sort(key=lambda r: (r["engine"] != "liggghts", r["want_threads"], r["repeat"]))
with open(os.path.join(out, "runs.csv"), "w") as f:
    f.write("engine,threads,repeat,particles,steps,wall_seconds,particle_steps_per_second,"
            "contacts_per_particle,platen_force_n\n")
    for r in rows:
        f.write(f"{r['engine']},{r['want_threads']},{r['repeat']},{r['particles']},{r['steps']},"
                f"{r['wall']:.4f},{r['pst']:.5g},{r['contacts']:.4f},{r['force']:.4f}\n")

groups = {}
for r in rows:
    groups.setdefault((r["engine"], r["want_threads"]), []).append(r)
med = {k: statistics.median(x["pst"] for x in g) for k, g in groups.items()}
steps_seen = sorted({r["steps"] for r in rows}); n_seen = sorted({r["particles"] for r in rows})

L = []
meta = os.path.join(out, "meta.txt")
L.append("# grainbreak vs LIGGGHTS: interleaved side-by-side benchmark\n")
if os.path.exists(meta):
    L.append("```\n" + open(meta).read().rstrip() + "\n```\n")
L.append("Throughput = particles x timed steps / wall seconds of the timed region "
         "(LIGGGHTS: its own `Loop time` of the timed run; grainbreak: `wall_seconds` of `bench --json`). "
         "Runs were interleaved per repeat: LIGGGHTS 1, grainbreak 1, LIGGGHTS 2, grainbreak 2.\n")
L.append("| engine | threads/ranks | runs | particles | steps | particle-steps/s min | median | max "
         "| wall s median | contacts/particle (mean) | platen force end, N (mean) |")
L.append("|---|---|---|---|---|---|---|---|---|---|---|")
for (eng, t), g in sorted(groups.items(), key=lambda kv: (kv[0][0] != "liggghts", kv[0][1])):
    p = [x["pst"] for x in g]
    L.append(f"| {eng} | {t} | {len(g)} | {g[0]['particles']} | {g[0]['steps']} | {min(p):.3g} "
             f"| {statistics.median(p):.3g} | {max(p):.3g} | {statistics.median(x['wall'] for x in g):.2f} "
             f"| {statistics.mean(x['contacts'] for x in g):.3f} | {statistics.mean(x['force'] for x in g):.2f} |")
L.append("")

def fmt(v):
    return "n/a" if v is None else f"{v:.3f}"

def paired(t):   # median over repeats of the per-repeat ratio (both runs of one repeat are adjacent in time)
    a = {r["repeat"]: r["pst"] for r in groups.get(("grainbreak", t), [])}
    b = {r["repeat"]: r["pst"] for r in groups.get(("liggghts", t), [])}
    q = [a[k] / b[k] for k in a if k in b]
    return statistics.median(q) if q else None

L.append("## Ratios\n")
L.append("| ratio | 1 thread | 2 threads |")
L.append("|---|---|---|")
rat = {t: (med[("grainbreak", t)] / med[("liggghts", t)]
           if ("grainbreak", t) in med and ("liggghts", t) in med else None) for t in (1, 2)}
L.append(f"| grainbreak / LIGGGHTS, ratio of median particle-steps/s | {fmt(rat[1])} | {fmt(rat[2])} |")
L.append(f"| grainbreak / LIGGGHTS, median of per-repeat ratios | {fmt(paired(1))} | {fmt(paired(2))} |")
L.append("")
L.append("| engine | speed-up 2 vs 1 (median / median) |")
L.append("|---|---|")
for eng in ("liggghts", "grainbreak"):
    s = med[(eng, 2)] / med[(eng, 1)] if (eng, 1) in med and (eng, 2) in med else None
    L.append(f"| {eng} | {fmt(s)} |")
L.append("")

# The vCPUs' cache-line round trip before each 2-thread/2-rank run (roundtrip.csv).
SHARED_NS = 200   # below: the two vCPUs share an L3
trip = {}
rt = os.path.join(out, "roundtrip.csv")
if os.path.exists(rt):
    for line in open(rt).read().splitlines()[1:]:
        e, t, r, ns = line.split(",")
        if ns:
            trip[(e, int(t), int(r))] = float(ns)
if trip:
    per = {(r["engine"], r["want_threads"], r["repeat"]): r["pst"] for r in rows}
    L.append("## Two threads, repeat by repeat, with the vCPUs' cache-line round trip\n")
    L.append(f"(measured just before each run by scripts/pingpong.c; under {SHARED_NS} ns the two "
             "vCPUs share an L3)\n")
    L.append("| repeat | LIGGGHTS 2 ranks, round trip ns | particle-steps/s | speed-up | "
             "grainbreak 2 threads, round trip ns | particle-steps/s | speed-up | ratio |")
    L.append("|---|---|---|---|---|---|---|---|")
    split = {}
    for rep in sorted({r["repeat"] for r in rows}):
        cells, sp = [], {}
        for eng in ("liggghts", "grainbreak"):
            two, one, ns = per.get((eng, 2, rep)), per.get((eng, 1, rep)), trip.get((eng, 2, rep))
            sp[eng] = two / one if two and one else None
            cells += ["n/a" if ns is None else f"{ns:.0f}", "n/a" if two is None else f"{two:.3g}",
                      fmt(sp[eng])]
            if sp[eng] is not None and ns is not None:
                split.setdefault((eng, ns < SHARED_NS), []).append(sp[eng])
        g2, l2 = per.get(("grainbreak", 2, rep)), per.get(("liggghts", 2, rep))
        L.append(f"| {rep} | " + " | ".join(cells) + f" | {fmt(g2 / l2 if g2 and l2 else None)} |")
    L.append("")
    L.append("| engine | vCPUs | runs | speed-up per repeat (2-thread run / 1-thread run of the repeat), median |")
    L.append("|---|---|---|---|")
    for (eng, shared), v in sorted(split.items()):
        L.append(f"| {eng} | {'share an L3' if shared else 'share no L3'} | {len(v)} | "
                 f"{statistics.median(v):.3f} (min {min(v):.3f}, max {max(v):.3f}) |")
    L.append("")
if len(steps_seen) > 1 or len(n_seen) > 1:
    problems.append(f"runs differ in steps {steps_seen} or particles {n_seen}: ratios compare unlike runs")
if problems:
    L.append("## Problems\n")
    L += [f"- {p}" for p in problems]
    L.append("")
for tag in ("start", "end"):
    fn = os.path.join(out, f"cpu_check_{tag}.txt")
    if os.path.exists(fn):
        L.append(f"## cpu_check.sh at the {tag}\n")
        L.append("(two copies at once taking ~1x the single time = 2 real cores; ~2x = 1 core's worth)\n")
        L.append("```\n" + open(fn).read().rstrip() + "\n```\n")
open(os.path.join(out, "summary.md"), "w").write("\n".join(L))
for p in problems:
    print("bench_peers: " + p, file=sys.stderr)
PY
}

if [[ "${1:-}" == "--summarize" ]]; then
  [[ $# -eq 2 ]] || { echo "usage: $0 --summarize OUTDIR" >&2; exit 2; }
  summarize "$(abspath "$2")"; cat "$(abspath "$2")/summary.md"; exit 0
fi
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then
  sed -n '2,21p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0
fi

# ---------------------------------------------------------------- arguments and checks
REPEATS=${1:-5}; STEPS=${2:-10000}; WARM=${3:-1000}; OUTDIR=$(abspath "${4:-bench-results}")
for v in REPEATS STEPS WARM; do
  [[ "${!v}" =~ ^[1-9][0-9]*$ ]] || { echo "bench_peers: $v must be a positive integer, got '${!v}'" >&2; exit 2; }
done

PEERS_SRC=${PEERS_DIR:-$ROOT/../shared/peers}
[[ -x "$PEERS_SRC/liggghts/run.sh" && -f "$PEERS_SRC/common/cpu_check.sh" ]] \
  || { echo "bench_peers: no peer problem at $PEERS_SRC (set PEERS_DIR)" >&2; exit 1; }

if [[ -n "${GRAINBREAK:-}" ]]; then
  case "$GRAINBREAK" in
    */*) GB=$(abspath "$GRAINBREAK") ;;
    *)   GB=$(command -v "$GRAINBREAK" || true) ;;
  esac
else
  GB=$ROOT/target/release/grainbreak
fi
[[ -n "$GB" && -x "$GB" ]] || { echo "bench_peers: grainbreak binary not found/executable: ${GB:-$GRAINBREAK} (cargo build --release, or set GRAINBREAK)" >&2; exit 1; }
for c in liggghts mpirun python3 bc; do
  command -v "$c" >/dev/null || { echo "bench_peers: '$c' not on PATH (apt-get install -y liggghts bc python3)" >&2; exit 1; }
done

if [[ -d "$OUTDIR" && -n "$(ls -A "$OUTDIR")" ]]; then
  echo "bench_peers: $OUTDIR is not empty; remove it or give another OUTDIR" >&2; exit 1
fi
mkdir -p "$OUTDIR"

WORK=$(mktemp -d "${TMPDIR:-/tmp}/bench_peers.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
cp -r "$PEERS_SRC/." "$WORK/peers"
chmod -R u+w "$WORK/peers"          # the shared folder is read-only; run.sh writes top.stl

{
  echo "date:        $(date -u '+%Y-%m-%d %H:%M:%S UTC')"
  echo "host:        $(uname -n) $(uname -srm), nproc=$(nproc)"
  echo "args:        REPEATS=$REPEATS STEPS=$STEPS WARM=$WARM"
  echo "grainbreak:  $GB ($(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo 'no commit')$( [[ -n "$(git -C "$ROOT" status --porcelain 2>/dev/null)" ]] && echo ', dirty tree'))"
  echo "liggghts:    $(dpkg-query -W -f='${Version}' liggghts 2>/dev/null || echo '?'), $(mpirun --version 2>/dev/null | head -1)"
  echo "peers from:  $PEERS_SRC"
} > "$OUTDIR/meta.txt"
cat "$OUTDIR/meta.txt"

echo "== cpu_check (start)"
bash "$WORK/peers/common/cpu_check.sh" | tee "$OUTDIR/cpu_check_start.txt"

FAILED=0
PINGPONG=
if command -v cc >/dev/null && cc -O2 -pthread "$ROOT/scripts/pingpong.c" -o "$WORK/pingpong" 2>/dev/null; then
  PINGPONG=$WORK/pingpong
else
  echo "bench_peers: no C compiler, so no cache-line round trips (roundtrip.csv stays empty)" >&2
fi
echo "engine,threads,repeat,round_trip_ns" > "$OUTDIR/roundtrip.csv"
roundtrip() {   # roundtrip ENGINE THREADS REP: the vCPUs' round trip just before a 2-thread run
  local ns=
  [[ -n "$PINGPONG" ]] && ns=$("$PINGPONG" | awk '{print $(NF-1)}')
  echo "$1,$2,$3,$ns" >> "$OUTDIR/roundtrip.csv"
}
stamp() { date +%s.%N; }
record() {   # record ENGINE THREADS REP RC T0 T1
  printf '%s %s threads=%s rep=%s rc=%s process_wall=%.2fs\n' "$(date -u +%H:%M:%S)" "$1" "$2" "$3" "$4" \
    "$(echo "$6 - $5" | bc)" | tee -a "$OUTDIR/progress.txt"
  [[ "$4" -eq 0 ]] || FAILED=$((FAILED + 1))
}
run_liggghts() {   # run_liggghts NP REP
  local log="$OUTDIR/liggghts_np$1_rep$2.log" t0 t1 rc=0
  t0=$(stamp)
  "$WORK/peers/liggghts/run.sh" "$1" "$STEPS" "$WARM" "$log" || rc=$?
  t1=$(stamp)
  record liggghts "$1" "$2" "$rc" "$t0" "$t1"
}
run_grainbreak() {   # run_grainbreak THREADS REP
  local base="$OUTDIR/grainbreak_t$1_rep$2" t0 t1 rc=0
  t0=$(stamp)
  (cd "$ROOT" && "$GB" bench --json --threads "$1" --steps "$STEPS" --warmup "$WARM") \
    > "$base.json" 2> "$base.stderr" || rc=$?
  t1=$(stamp)
  record grainbreak "$1" "$2" "$rc" "$t0" "$t1"
}

for rep in $(seq 1 "$REPEATS"); do
  echo "== repeat $rep/$REPEATS"
  run_liggghts 1 "$rep"
  run_grainbreak 1 "$rep"
  roundtrip liggghts 2 "$rep"
  run_liggghts 2 "$rep"
  roundtrip grainbreak 2 "$rep"
  run_grainbreak 2 "$rep"
done

echo "== cpu_check (end)"
bash "$WORK/peers/common/cpu_check.sh" | tee "$OUTDIR/cpu_check_end.txt"

summarize "$OUTDIR"
cat "$OUTDIR/summary.md"
echo
echo "bench_peers: results in $OUTDIR (runs.csv, summary.md, raw logs)"
if [[ $FAILED -gt 0 ]]; then
  echo "bench_peers: $FAILED run(s) exited non-zero, see progress.txt and the logs" >&2
  exit 1
fi
