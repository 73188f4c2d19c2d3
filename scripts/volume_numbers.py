#!/usr/bin/env python3
"""The numbers of docs/crushing.md's "Fragments that make room" from finished run folders
(pure Python, no packages).

    python3 scripts/volume_numbers.py NAME=DIR [NAME=DIR ...]

Each DIR is a run folder (with summary.json) or a folder of them (`seed-*`, or any
sub-folders holding a summary.json). Per run it prints the steps, wall time, particles, the
void ratio (geometric and nominal) at the largest stress, the largest hidden volume of any
record, the releases (median and 99th percentile separation inertial number, peak speed,
median length per stage and the longest), the crushes near a release, and the energy of the releases
against Σ σ_v ΔV and where the energy went (friction, damping, platen work: the change of
each term of energy.csv over the crushing stages, those after the last record without
crushing). Per NAME it prints the mean and range over its runs.
"""
import csv, glob, json, os, sys


def runs_of(arg):
    name, _, d = arg.partition('=')
    if not d:
        sys.exit(f'argument {arg!r}: expected NAME=DIR')
    d = d.rstrip('/')
    if os.path.exists(os.path.join(d, 'summary.json')):
        return name, [d]
    found = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(d, '*', 'summary.json')))
    if not found:
        sys.exit(f'{name}: no run folder (summary.json) in {d} or below it')
    return name, found


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def fl(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return float('nan')


def one(d):
    s = json.load(open(os.path.join(d, 'summary.json')))
    comp = rows(os.path.join(d, 'compression.csv'))
    energy = rows(os.path.join(d, 'energy.csv'))
    peak = max(comp, key=lambda r: fl(r['sigma_v_pa']))
    c = s.get('crushing', {})
    # The crushing stages: from the last record before the first crush to the peak.
    first = next((k for k, r in enumerate(comp) if int(r['n_crushed']) > 0), None)
    k_peak = comp.index(peak)
    e0, e1 = (energy[max(first - 1, 0)], energy[k_peak]) if first is not None else (None, None)
    delta = (lambda key: fl(e1[key]) - fl(e0[key])) if e0 else (lambda key: float('nan'))
    return {
        'steps': s['steps'],
        'wall_s': s['wall_seconds'],
        'particles': s['n_particles_final'],
        'events': s['n_crush_events'],
        'sigma_peak_mpa': fl(peak['sigma_v_pa']) / 1e6,
        'e_peak': fl(peak['void_ratio']),
        'e_nominal_peak': fl(peak.get('void_ratio_nominal')),
        'hidden_max_pct': 100 * max(fl(r.get('hidden_volume_fraction')) for r in comp),
        'isep_p50': c.get('release_inertial_number_p50'),
        'isep_p99': c.get('release_inertial_number_p99'),
        'isep_max': c.get('release_max_inertial_number'),
        'above_goal': c.get('release_fraction_above_goal'),
        'peak_speed': c.get('release_peak_speed_m_s'),
        'release_steps_p50': [fl(r.get('release_steps_p50')) for r in comp[: k_peak + 1]
                              if r.get('release_steps_p50') not in (None, '')],
        'release_steps_max': max((int(fl(r.get('release_steps_max')) or 0) for r in comp
                                  if r.get('release_steps_max') not in (None, '')), default=None),
        'near_release': c.get('crushes_near_release'),
        'release_j': delta('release_j'),
        'sigma_dv_j': sum(fl(r.get('release_sigma_dv_j')) for r in comp[: k_peak + 1]),
        'friction_j': delta('friction_j'),
        'damping_j': delta('viscous_j') + delta('local_damping_j'),
        'boundary_j': delta('boundary_work_j'),
        'de_constant_stress': [
            round(fl(r['void_ratio']) - fl(r['void_ratio_at_target']), 4)
            for r in comp[: k_peak + 1]
            if r.get('void_ratio_at_target') not in (None, '') and int(r['n_crushed']) > 0
        ],
    }


def fmt(v):
    if v is None:
        return '-'
    if isinstance(v, list):
        return '[' + ', '.join(fmt(x) for x in v) + ']'
    if isinstance(v, float):
        if v != v:
            return 'nan'
        return f'{v:.4g}'
    return str(v)


if len(sys.argv) < 2:
    sys.exit(__doc__)
for arg in sys.argv[1:]:
    name, dirs = runs_of(arg)
    results = [(d, one(d)) for d in dirs]
    keys = list(results[0][1].keys())
    print(f'## {name}')
    for d, r in results:
        print(f'  {d}')
        print('    ' + ', '.join(f'{k} {fmt(r[k])}' for k in keys))
    if len(results) > 1:
        num = [k for k in keys if all(isinstance(r[k], (int, float)) for _, r in results)]
        print('  mean [min, max]: ' + ', '.join(
            f'{k} {fmt(sum(r[k] for _, r in results) / len(results))} '
            f'[{fmt(min(r[k] for _, r in results))}, {fmt(max(r[k] for _, r in results))}]'
            for k in num))
