#!/usr/bin/env python3
"""Numbers for docs/validation.md from finished run folders (pure Python, no packages).

    python3 scripts/validation_numbers.py NAME=DIR [NAME=DIR ...]

Each DIR is a run folder (with summary.json) or a folder of them (`seed-*`, as `grainbreak
study` writes one per config). Every table of docs/validation.md is printed from these files:
summary.json, compression.csv, grading.csv, particle_stats.csv and prediction/prediction.csv.
"""
import csv, json, math, os, sys, glob


def group(arg):
    name, _, d = arg.partition('=')
    if not d:
        sys.exit(f'argument {arg!r}: expected NAME=DIR')
    d = d.rstrip('/') + '/'
    runs = [d] if os.path.exists(d + 'summary.json') else sorted(glob.glob(d + 'seed-*/'))
    if not runs:
        sys.exit(f'{name}: no run folder (summary.json) in {d} or its seed-*/ folders')
    return name, runs


if len(sys.argv) < 2:
    sys.exit(__doc__)
GROUPS = [group(a) for a in sys.argv[1:]]


def rd(p):
    with open(p) as f:
        return list(csv.DictReader(f))


def fl(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return float('nan')


def linfit(xs, ys):
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys))
    a = sxy / sxx
    b = my - a * mx
    res = [y - (a * x + b) for x, y in zip(xs, ys)]
    syy = sum((y - my) ** 2 for y in ys)
    r2 = 1 - sum(r * r for r in res) / syy if syy > 0 else float('nan')
    return a, b, r2, res


def loading(rows):
    out, smax = [], -1
    for r in rows:
        s = fl(r['sigma_v_pa'])
        if s > smax:
            out.append(r)
            smax = s
        else:
            break
    return out


def mr(vals, fmt='{:.3g}'):
    v = [x for x in vals if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not v:
        return 'n/a'
    m = sum(v) / len(v)
    if len(v) == 1:
        return fmt.format(m)
    return (fmt + ' [' + fmt + ', ' + fmt + ']').format(m, min(v), max(v))


def interp_log(xs, ys, x):
    lx = [math.log10(a) for a in xs]
    t = math.log10(x)
    if t <= lx[0]:
        return ys[0]
    for i in range(1, len(lx)):
        if t <= lx[i]:
            w = (t - lx[i - 1]) / (lx[i] - lx[i - 1])
            return ys[i - 1] * (1 - w) + ys[i] * w
    return ys[-1]


def fractal_r2(run, row):
    """Refit D at the state `row` with the rules of analysis.md, to get R^2 and sieve count."""
    g = [r for r in rd(run + 'grading.csv') if r['stage'] == row['stage'] and r['step'] == row['step']]
    lo, hi = fl(row['fractal_fit_low_m']), fl(row['fractal_fit_high_m'])
    if math.isnan(lo):
        return None
    pts = [(math.log10(fl(r['sieve_m'])), math.log10(fl(r['percent_passing']))) for r in g
           if lo * 0.999 <= fl(r['sieve_m']) <= hi * 1.001 and 0.1 <= fl(r['percent_passing']) < 100]
    if len(pts) < 3:
        return None
    a, b, r2, _ = linfit([p[0] for p in pts], [p[1] for p in pts])
    return 3 - a, r2, len(pts)


def run_numbers(run):
    S = json.load(open(run + 'summary.json'))
    C = rd(run + 'compression.csv')
    L = loading(C)
    d = {'S': S, 'C': C, 'L': L}
    sig = [fl(r['sigma_v_pa']) for r in L]
    e = [fl(r['void_ratio']) for r in L]
    ys = S.get('yield_stress_pa')
    # NCL as the tool fits it
    if ys:
        ncl = [i for i, s in enumerate(sig) if s >= ys]
        if len(ncl) >= 2:
            a, b, r2, res = linfit([math.log10(sig[i]) for i in ncl], [math.log10(e[i]) for i in ncl])
            d['ncl'] = (-a, r2, res, len(ncl), sig[ncl[0]], sig[ncl[-1]])
    # local slopes between successive loading states
    d['local'] = [(sig[i - 1], sig[i], -(math.log10(e[i]) - math.log10(e[i - 1])) / (math.log10(sig[i]) - math.log10(sig[i - 1])))
                  for i in range(1, len(sig))]
    # fit over the last 4 loading states (wider NCL window)
    if len(sig) >= 4:
        a, b, r2, res = linfit([math.log10(s) for s in sig[-4:]], [math.log10(x) for x in e[-4:]])
        d['ncl4'] = (-a, r2, res, sig[-4], sig[-1])
    last = L[-1]
    d['last'] = last
    d['frac'] = fractal_r2(run, last)
    # the run's own analytic prediction
    pp = run + 'prediction/prediction.csv'
    if os.path.exists(pp):
        P = rd(pp)
        ps = [fl(r['sigma_v_pa']) for r in P]
        d['pred'] = []
        for r in L:
            s = fl(r['sigma_v_pa'])
            if ps[0] <= s <= ps[-1] * 1.0001:
                d['pred'].append((s, fl(r['crushed_fraction']), interp_log(ps, [fl(x['crushed_fraction']) for x in P], s),
                                  fl(r['br_hardin']), interp_log(ps, [fl(x['br_hardin']) for x in P], s),
                                  fl(r['br_einav']), interp_log(ps, [fl(x['br_einav']) for x in P], s),
                                  fl(r['d50_m']), interp_log(ps, [fl(x['d50_m']) for x in P], s)))
    d['stats'] = rd(run + 'particle_stats.csv')
    return d


def main():
    GROUPS[:] = [(n, [r for r in rs if os.path.exists(r + 'summary.json')]) for n, rs in GROUPS]
    R = {name: [run_numbers(r) for r in runs] for name, runs in GROUPS if runs}
    out = []
    p = out.append
    p('# runs')
    for name, runs in GROUPS:
        for r in runs:
            S = json.load(open(r + 'summary.json'))
            p(f"{name} {r} seed={S['seed']} completed={S['completed']} err={S['error']} wall={S['wall_seconds']:.0f}s "
              f"N0={S['n_particles_initial']} Nf={S['n_particles_final']} e0={S['initial_void_ratio']:.4f} ef={S['final_void_ratio']:.4f} "
              f"crushed_orig={S['n_original_grains_crushed']} events={S['n_crush_events']} pred_err={S['prediction_error']}")
    p('\n# summary keys (mean [min,max] over seeds)')
    keys = ['initial_void_ratio', 'yield_stress_pa', 'yield_stress_casagrande_pa', 'compression_index', 'swelling_index',
            'ncl_log_slope', 'ncl_fit_low_pa', 'ncl_fit_high_pa', 'k0_before_yield', 'k0_after_yield', 'k0_unloading', 'wall_seconds']
    for name, ds in R.items():
        p(name + ': ' + '; '.join(f"{k}={mr([d['S'].get(k) for d in ds])}" for k in keys))
    p('\n# NCL (tool range): slope, R2, residuals(log10 e), n, range')
    for name, ds in R.items():
        for d in ds:
            if 'ncl' in d:
                s, r2, res, n, lo, hi = d['ncl']
                p(f"{name} seed{d['S']['seed']}: slope={s:.4f} R2={r2:.5f} n={n} {lo/1e6:.2f}-{hi/1e6:.2f} MPa res={[round(x,4) for x in res]}")
            if 'ncl4' in d:
                s, r2, res, lo, hi = d['ncl4']
                p(f"   last-4 fit: slope={s:.4f} R2={r2:.5f} {lo/1e6:.2f}-{hi/1e6:.2f} MPa res={[round(x,4) for x in res]}")
            p('   local slopes: ' + ', '.join(f"{a/1e6:.2g}-{b/1e6:.2g}:{s:.3f}" for a, b, s in d['local']))
    p('\n# fractal dimension at the largest stress (D, fit range, refit D, R2, n sieves), crushed fraction, B_r')
    for name, ds in R.items():
        for d in ds:
            l = d['last']
            p(f"{name} seed{d['S']['seed']}: sigma={fl(l['sigma_v_pa'])/1e6:.2f} MPa D={fl(l['fractal_dimension']):.3f} "
              f"fit {fl(l['fractal_fit_low_m'])*1e3:.3f}-{fl(l['fractal_fit_high_m'])*1e3:.3f} mm refit={d['frac']} "
              f"cf={fl(l['crushed_fraction']):.3f} Br={fl(l['br_hardin']):.4f} Br*={fl(l['br_einav']):.4f} e={fl(l['void_ratio']):.4f} "
              f"cu={l['cu']} d50={fl(l['d50_m'])*1e3:.3f}mm")
    p('\n# per-state table per group (target stress): sigma_v, e, K0, crushed fraction, Br, Br*, D  -- mean [min,max]')
    for name, ds in R.items():
        p(f'## {name}')
        targets = [r['target_pa'] for r in ds[0]['L']]
        for t in targets:
            rows = [next((r for r in d['L'] if r['target_pa'] == t), None) for d in ds]
            rows = [r for r in rows if r]
            g = lambda k: [fl(r[k]) for r in rows]
            p(f"  {fl(t)/1e6:7.3f} MPa: sv={mr([x/1e6 for x in g('sigma_v_pa')])} e={mr(g('void_ratio'),'{:.4f}')} K0={mr(g('k0'),'{:.3f}')} "
              f"cf={mr(g('crushed_fraction'),'{:.4f}')} Br={mr(g('br_hardin'),'{:.4f}')} Br*={mr(g('br_einav'),'{:.4f}')} D={mr(g('fractal_dimension'),'{:.2f}')} Z={mr(g('coordination_number'),'{:.2f}')}")
    p('\n# DEM vs prediction at DEM loading stresses: sigma, cf DEM/pred, Br DEM/pred, Br* DEM/pred, d50 DEM/pred (mm)')
    for name, ds in R.items():
        for d in ds:
            if 'pred' not in d:
                p(f'{name} seed{d["S"]["seed"]}: no prediction')
                continue
            p(f'## {name} seed{d["S"]["seed"]}')
            for t in d['pred']:
                p(f"  {t[0]/1e6:7.3f}: cf {t[1]:.4f}/{t[2]:.4f}  Br {t[3]:.4f}/{t[4]:.4f}  Br* {t[5]:.4f}/{t[6]:.4f}  d50 {t[7]*1e3:.3f}/{t[8]*1e3:.3f}")
    p('\n# per-bin stats at chosen states: I_d bin, count, rattlers, Z, f_mean, f_p50, p_crush (mean over seeds)')
    for name, ds in R.items():
        stages = sorted({int(r['stage']) for r in ds[0]['stats']})
        p(f'## {name}')
        for st in [0, 4, 8, 9, 10, 11]:
            if st not in stages:
                continue
            sv = [fl(next(r for r in d['stats'] if int(r['stage']) == st)['sigma_v_pa']) for d in ds]
            p(f'  stage {st} sigma_v {mr([x/1e6 for x in sv])} MPa')
            bins = [(r['i_d_low'], r['i_d_high']) for r in ds[0]['stats'] if int(r['stage']) == st]
            for lo, hi in bins:
                rows = [next(r for r in d['stats'] if int(r['stage']) == st and r['i_d_low'] == lo) for d in ds]
                cnt = [fl(r['count']) for r in rows]
                if sum(cnt) == 0:
                    continue
                g = lambda k: [fl(r[k]) for r in rows if fl(r['count']) > 0]
                p(f"    I_d {fl(lo):.3f}-{fl(hi):.3f}: n={mr(cnt,'{:.0f}')} ratt={mr([fl(r['n_rattlers']) for r in rows],'{:.0f}')} Z={mr(g('coordination_mean'),'{:.2f}')} "
                  f"f_mean={mr(g('f_mean'),'{:.3f}')} f_p50={mr(g('f_p50'),'{:.3f}')} p_crush={mr([fl(r['p_crush']) for r in rows],'{:.3f}')}")
    p('\n# crushing probability per I_d bin over the loading: weighted = sum(p_crush*count_prev)/sum(count_prev) over loading states 1..max;')
    p('#   tool = mean of p_crush over all states with stage>0 (loading+unloading, empty bins as 0), as compare_crushing_probability plots it')
    for name, ds in R.items():
        p(f'## {name}')
        bins = sorted({(r['i_d_low'], r['i_d_high']) for r in ds[0]['stats']}, key=lambda b: fl(b[0]))
        nload = len(ds[0]['L'])
        for lo, hi in bins:
            num = den = 0.0
            tool_sum = tool_n = 0.0
            for d in ds:
                st = {int(r['stage']): r for r in d['stats'] if r['i_d_low'] == lo}
                for s in sorted(st):
                    if s == 0:
                        continue
                    tool_sum += fl(st[s]['p_crush']); tool_n += 1
                    if s < len(d['L']) and (s - 1) in st:
                        c = fl(st[s - 1]['count'])
                        num += fl(st[s]['p_crush']) * c
                        den += c
            if den == 0 and tool_sum == 0:
                continue
            p(f"  I_d {fl(lo):.3f}-{fl(hi):.3f}: grains seen={den:.0f} crushed={num:.0f} weighted={num/den if den else float('nan'):.4f} tool={tool_sum/tool_n:.4f}")
    p('\n# H/W persistence (sum hazard / sum weight) per group, all bins, per loading state')
    for name, ds in R.items():
        line = []
        for s in range(1, len(ds[0]['L'])):
            h = sum(fl(r['hazard_sum']) for d in ds for r in d['stats'] if int(r['stage']) == s)
            w = sum(fl(r['weight_sum']) for d in ds for r in d['stats'] if int(r['stage']) == s)
            if w > 0:
                line.append(f"{s}:{h/w:.2f}")
        p(f'{name}: ' + ' '.join(line))
    print('\n'.join(out))


main()


def per_stage_bins():
    print('\n# per-bin crushing fraction per loading interval (pooled over seeds: sum crushed / sum count at previous state)')
    for name, runs in GROUPS:
        runs = [r for r in runs if os.path.exists(r + 'summary.json')]
        if not runs:
            continue
        print(f'## {name}')
        data = [(rd(r + 'particle_stats.csv'), loading(rd(r + 'compression.csv'))) for r in runs]
        nl = min(len(L) for _, L in data)
        for s in range(7, nl):
            bins = sorted({(x['i_d_low'], x['i_d_high']) for st, _ in data for x in st}, key=lambda b: fl(b[0]))
            parts = []
            for lo, hi in bins:
                num = den = 0.0
                for st, _ in data:
                    prev = next((x for x in st if int(x['stage']) == s - 1 and x['i_d_low'] == lo), None)
                    cur = next((x for x in st if int(x['stage']) == s and x['i_d_low'] == lo), None)
                    if prev and cur:
                        c = fl(prev['count']); num += fl(cur['p_crush']) * c; den += c
                if den >= 1:
                    parts.append(f"{math.sqrt(fl(lo)*fl(hi)):.2f}:{num/den:.3f}(n={den:.0f})")
            sv0 = sum(fl(L[s - 1]['sigma_v_pa']) for _, L in data) / len(data) / 1e6
            sv1 = sum(fl(L[s]['sigma_v_pa']) for _, L in data) / len(data) / 1e6
            print(f'  {sv0:.1f}->{sv1:.1f} MPa: ' + ' '.join(parts))


per_stage_bins()
