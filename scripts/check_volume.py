#!/usr/bin/env python3
"""Monte-Carlo check of the void ratio of a finished run folder (Python 3.11 + numpy).

    python3 scripts/check_volume.py DIR [--points N] [--seed S] [--records 0,3,8]
                                        [--e-tolerance 0.01] [--hidden-limit 0.005]
                                        [--csv FILE] [--no-fail]

    (needs numpy: pip install numpy)

An independent check, sharing no code with the Rust engine. For each recorded state k of
the run folder DIR it reads the spheres of DIR/vtk/particles_NNNN.vtu (NNNN = k, from 0000),
the reported void ratio from row k of DIR/compression.csv, and the cell geometry from
DIR/summary.json ("cell": radius_m and, per record, bottom_m / top_m; a run written before
that field existed falls back to R = cell_diameter_m/2, bottom 0, top = initial_height_m *
(1 - axial_strain)). It then estimates by Monte-Carlo, with N uniform points in the cell,
the volume V_union of (union of the spheres) intersected with the cell, and prints per record

    e_mc      = V_cell / (V_union + lost) - 1   (lost = lost_volume_m3 of the row, else 0)
    e_nom     = V_cell / sum(4/3 pi r^3) - 1    (whole spheres, overlaps counted twice)
    hidden_mc = (sum V - V_union) / sum V       (sum V counts whole spheres, so any part of a
                                                 sphere outside the cell, e.g. a cap through
                                                 a wall, counts as hidden too)

next to what the run reports (void_ratio, and when present void_ratio_nominal,
void_ratio_spheres, hidden_volume_fraction). A record passes when |void_ratio - e_mc| <=
--e-tolerance and hidden_mc <= --hidden-limit. Exit status: 0 when every checked record
passes (or with --no-fail), 1 when one fails, 2 for bad arguments or a missing/unreadable file.

The points are drawn from numpy's default_rng([seed, record]), so a record gives the same
numbers whether it is checked alone (--records) or with the others. The standard error of
V_union is V_cell * sqrt(phi (1 - phi) / N), phi the covered fraction; e_mc's is propagated
from it. Spheres are grouped by radius into classes a factor 2 apart, each with its own
uniform grid hash (cell size = largest radius of the class, so the 27 neighbour cells of a
point hold every sphere of the class that can contain it); points already covered are
dropped before the next class is tested.
"""
import argparse, base64, csv, json, math, os, re, struct, sys, time
import xml.etree.ElementTree as ET

try:
    import numpy as np
except ImportError:  # pragma: no cover
    sys.exit('check_volume.py needs numpy: pip install numpy')

BATCH_POINTS = 250_000      # points drawn and tested at a time
MAX_PAIRS = 3_000_000       # point-sphere pairs tested at a time (bounds memory, ~0.5 GB)
MAX_GRID_CELLS = 16_000_000  # grid cells per radius class (2 int64 tables: 256 MB at most)


class InputError(Exception):
    """A missing or unreadable input file; the message names it."""


# ---------------------------------------------------------------------------------- reading

_DTYPES = {'Float64': '<f8', 'Float32': '<f4', 'Int64': '<i8', 'Int32': '<i4',
           'UInt64': '<u8', 'UInt32': '<u4', 'Int8': '<i1', 'UInt8': '<u1'}


def _decode_array(el, header_fmt, path, what):
    fmt = el.get('format', 'ascii')
    dtype = _DTYPES.get(el.get('type'))
    if dtype is None:
        raise InputError(f'{path}: {what}: unsupported DataArray type {el.get("type")!r}')
    text = (el.text or '').strip()
    if fmt == 'ascii':
        return np.array(text.split(), dtype=dtype).astype(np.float64)
    if fmt != 'binary':
        raise InputError(f'{path}: {what}: unsupported DataArray format {fmt!r}')
    text = ''.join(text.split())
    hsize = struct.calcsize(header_fmt)
    hlen = 4 * math.ceil(hsize / 3)  # base64 length of the header alone
    try:
        if len(text) > hlen and text[hlen - 1] == '=':
            # header and data encoded as two separate base64 streams (VTK's own writer)
            head = base64.b64decode(text[:hlen])
            nbytes = struct.unpack(header_fmt, head[:hsize])[0]
            body = base64.b64decode(text[hlen:])
        else:
            raw = base64.b64decode(text)
            nbytes = struct.unpack(header_fmt, raw[:hsize])[0]
            body = raw[hsize:]
    except (ValueError, struct.error) as exc:
        raise InputError(f'{path}: {what}: bad base64 data ({exc})')
    if len(body) < nbytes:
        raise InputError(f'{path}: {what}: header says {nbytes} bytes, only {len(body)} present')
    return np.frombuffer(body[:nbytes], dtype=dtype).astype(np.float64)


def read_vtu(path):
    """Centres (n, 3) and radii (n,) in m from a VTK XML UnstructuredGrid file."""
    if not os.path.isfile(path):
        raise InputError(f'{path}: no such file')
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputError(f'{path}: not readable XML ({exc})')
    if root.get('compressor'):
        raise InputError(f'{path}: compressed VTU ({root.get("compressor")}) is not supported')
    if root.get('byte_order', 'LittleEndian') != 'LittleEndian':
        raise InputError(f'{path}: byte_order {root.get("byte_order")!r} is not supported')
    header_fmt = {'UInt64': '<Q', 'UInt32': '<I'}.get(root.get('header_type', 'UInt32'))
    if header_fmt is None:
        raise InputError(f'{path}: header_type {root.get("header_type")!r} is not supported')
    piece = root.find('./UnstructuredGrid/Piece')
    if piece is None:
        raise InputError(f'{path}: no UnstructuredGrid/Piece element')
    pts_el = piece.find('./Points/DataArray')
    rad_el = piece.find('./PointData/DataArray[@Name="radius"]')
    if pts_el is None:
        raise InputError(f'{path}: no Points DataArray')
    if rad_el is None:
        raise InputError(f'{path}: no PointData DataArray named "radius"')
    ncomp = int(pts_el.get('NumberOfComponents', '3'))
    if ncomp != 3:
        raise InputError(f'{path}: Points has {ncomp} components, expected 3')
    centres = _decode_array(pts_el, header_fmt, path, 'Points').reshape(-1, 3)
    radii = _decode_array(rad_el, header_fmt, path, 'radius')
    n = int(piece.get('NumberOfPoints', len(radii)))
    if len(centres) != n or len(radii) != n:
        raise InputError(f'{path}: NumberOfPoints={n} but {len(centres)} centres and '
                         f'{len(radii)} radii')
    if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(radii))):
        raise InputError(f'{path}: non-finite centre or radius')
    return centres, radii


def read_rows(path):
    if not os.path.isfile(path):
        raise InputError(f'{path}: no such file')
    with open(path, newline='') as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise InputError(f'{path}: no data rows')
    if 'void_ratio' not in rows[0]:
        raise InputError(f'{path}: no void_ratio column')
    return rows


def read_summary(path):
    if not os.path.isfile(path):
        raise InputError(f'{path}: no such file')
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as exc:
        raise InputError(f'{path}: not valid JSON ({exc})')


def fl(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return float('nan')


def geometry(summary, rows, k, spath):
    """(R, z_bottom, z_top, source) of record k."""
    cell = summary.get('cell')
    if isinstance(cell, dict) and 'radius_m' in cell:
        states = {int(s['record']): s for s in cell.get('states', [])}
        if k not in states:
            raise InputError(f'{spath}: cell.states has no entry for record {k}')
        s = states[k]
        return float(cell['radius_m']), float(s['bottom_m']), float(s['top_m']), \
            'summary.json cell (radius_m, states[].bottom_m/top_m)'
    try:
        R = float(summary['cell_diameter_m']) / 2
        h0 = float(summary['initial_height_m'])
    except (KeyError, TypeError, ValueError):
        raise InputError(f'{spath}: neither "cell" nor cell_diameter_m/initial_height_m')
    strain = fl(rows[k].get('axial_strain'))
    if math.isnan(strain):
        raise InputError(f'compression.csv row {k}: no axial_strain for the fallback geometry')
    return R, 0.0, h0 * (1 - strain), \
        'fallback: R = cell_diameter_m/2, bottom = 0, top = initial_height_m*(1-axial_strain)'


# ---------------------------------------------------------------------------- Monte-Carlo

class _Level:
    """Uniform grid hash of the spheres of one radius class, as a dense table over a box that
    holds the cell and the spheres with one spare layer of grid cells all round (so the 27
    neighbours of any point of the cell are in the table). Grid cell size h >= the largest
    radius of the class, so a sphere that contains a point has its centre in one of the 27
    grid cells around the point's."""

    OFFSETS = sorted(((dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                      for dz in (-1, 0, 1)), key=lambda o: abs(o[0]) + abs(o[1]) + abs(o[2]))

    def __init__(self, centres, radii, lo, hi):
        h = float(radii.max()) * (1 + 1e-9)
        h = max(h, (float(np.prod(hi - lo)) / MAX_GRID_CELLS) ** (1 / 3))  # bound the table
        self.h = h
        self.origin = lo - h
        self.dims = np.floor((hi - lo) / h).astype(np.int64) + 3
        self.stride = np.array([self.dims[1] * self.dims[2], self.dims[2], 1], dtype=np.int64)
        key = self.keys(centres)
        order = np.argsort(key, kind='stable')
        key = key[order]
        self.c = np.ascontiguousarray(centres[order])
        self.r2 = radii[order] ** 2
        ncell = int(np.prod(self.dims))
        self.count = np.bincount(key, minlength=ncell).astype(np.int64)
        self.start = np.cumsum(self.count) - self.count
        self.dlin = [int(np.dot(off, self.stride)) for off in self.OFFSETS]

    def keys(self, x):
        idx = np.floor((x - self.origin) / self.h).astype(np.int64)
        np.clip(idx, 1, self.dims - 2, out=idx)  # only round-off can move a point outside
        return idx @ self.stride

    def covered(self, pts):
        """Boolean mask: which of pts (m, 3) lie in at least one sphere of this level."""
        cov = np.zeros(len(pts), dtype=bool)
        base = self.keys(pts)
        for dl in self.dlin:
            pidx = np.flatnonzero(~cov)
            if len(pidx) == 0:
                break
            nb = base[pidx] + dl
            cnt = self.count[nb]
            ok = cnt > 0
            pidx, nb, cnt = pidx[ok], nb[ok], cnt[ok]
            if len(pidx) == 0:
                continue
            st = self.start[nb]
            ends = np.cumsum(cnt)
            lo = 0
            while lo < len(pidx):
                # the largest hi with pairs(lo..hi) <= MAX_PAIRS (at least one point)
                before = ends[lo - 1] if lo else 0
                hi = int(np.searchsorted(ends, before + MAX_PAIRS, side='right'))
                hi = max(hi, lo + 1)
                c = cnt[lo:hi]
                tot = int(c.sum())
                first = np.cumsum(c) - c  # index of each point's first pair
                pi = np.repeat(pidx[lo:hi], c)
                si = np.repeat(st[lo:hi] - first, c) + np.arange(tot, dtype=np.int64)
                d = pts[pi] - self.c[si]
                hit = np.einsum('ij,ij->i', d, d) <= self.r2[si]
                cov[pi[hit]] = True
                lo = hi
        return cov


def build_levels(centres, radii, R, zb, zt):
    """Grid hashes by radius class (r in (r_max/2^(k+1), r_max/2^k]), largest first."""
    keep = radii > 0
    centres, radii = centres[keep], radii[keep]
    if len(radii) == 0:
        return []
    lo = np.minimum(centres.min(axis=0), [-R, -R, zb])
    hi = np.maximum(centres.max(axis=0), [R, R, zt])
    cls = np.floor(np.log2(radii.max() / radii)).astype(np.int64)
    cls = np.clip(cls, 0, 15)  # radii below r_max/2^16 share the last class
    return [_Level(centres[cls == k], radii[cls == k], lo, hi) for k in np.unique(cls)]


def sample_cylinder(rng, m, R, zb, zt):
    rho = R * np.sqrt(rng.random(m))
    th = 2 * math.pi * rng.random(m)
    z = zb + (zt - zb) * rng.random(m)
    return np.column_stack((rho * np.cos(th), rho * np.sin(th), z))


def covered_count(centres, radii, R, zb, zt, n_points, rng):
    """How many of n_points uniform points in the cylinder lie in the union of the balls."""
    levels = build_levels(centres, radii, R, zb, zt)
    hits = 0
    done = 0
    while done < n_points:
        m = min(BATCH_POINTS, n_points - done)
        pts = sample_cylinder(rng, m, R, zb, zt)
        alive = np.arange(m)
        for lev in levels:
            if len(alive) == 0:
                break
            alive = alive[~lev.covered(pts[alive])]
        hits += m - len(alive)
        done += m
    return hits


# ---------------------------------------------------------------------------------- driver

def parse_records(text, n_rows, csv_path):
    if text is None:
        return list(range(n_rows))
    try:
        recs = [int(t) for t in text.split(',') if t.strip() != '']
    except ValueError:
        raise InputError(f'--records {text!r}: expected comma-separated integers, e.g. 0,3,8')
    if not recs:
        raise InputError(f'--records {text!r}: no record given')
    bad = [k for k in recs if k < 0 or k >= n_rows]
    if bad:
        raise InputError(f'--records: {bad} not in {csv_path} (records 0..{n_rows - 1})')
    return recs


def check_record(d, rows, summary, k, args, spath):
    row = rows[k]
    vtu = os.path.join(d, 'vtk', f'particles_{k:04d}.vtu')
    R, zb, zt, source = geometry(summary, rows, k, spath)
    if not (R > 0 and zt > zb):
        raise InputError(f'{spath}: record {k}: degenerate cell R={R} bottom={zb} top={zt}')
    t0 = time.perf_counter()
    centres, radii = read_vtu(vtu)
    rng = np.random.default_rng([args.seed, k])
    hits = covered_count(centres, radii, R, zb, zt, args.points, rng)
    secs = time.perf_counter() - t0

    v_cell = math.pi * R * R * (zt - zb)
    sum_v = float(np.sum(4 / 3 * math.pi * radii ** 3))
    phi = hits / args.points
    v_union = v_cell * phi
    se_union = v_cell * math.sqrt(phi * (1 - phi) / args.points)
    lost = fl(row.get('lost_volume_m3'))
    lost = 0.0 if math.isnan(lost) else lost
    solid = v_union + lost
    e_mc = v_cell / solid - 1 if solid > 0 else float('inf')
    se_e = v_cell * se_union / solid ** 2 if solid > 0 else float('inf')
    hidden_mc = (sum_v - v_union) / sum_v if sum_v > 0 else float('nan')
    se_hidden = se_union / sum_v if sum_v > 0 else float('nan')
    e_rep = fl(row.get('void_ratio'))
    de = abs(e_rep - e_mc)
    hid_rep = fl(row.get('hidden_volume_fraction'))
    ok_e = de <= args.e_tolerance
    ok_h = hidden_mc <= args.hidden_limit
    h_csv = fl(row.get('height_m'))
    return dict(
        record=k, n_spheres=len(radii), void_ratio=e_rep, e_mc=e_mc, e_mc_se=se_e,
        abs_de=de, e_nominal_script=v_cell / sum_v - 1 if sum_v > 0 else float('nan'),
        void_ratio_nominal=fl(row.get('void_ratio_nominal')),
        void_ratio_spheres=fl(row.get('void_ratio_spheres')),
        hidden_mc=hidden_mc, hidden_mc_se=se_hidden, hidden_reported=hid_rep,
        abs_dhidden=abs(hid_rep - hidden_mc), lost_volume_m3=lost,
        cell_radius_m=R, bottom_m=zb, top_m=zt, height_csv_m=h_csv,
        v_cell_m3=v_cell, v_spheres_m3=sum_v, v_union_m3=v_union, v_union_se_m3=se_union,
        covered_fraction=phi, seconds=secs,
        pass_e=ok_e, pass_hidden=ok_h, result='pass' if ok_e and ok_h else 'FAIL',
        _source=source)


def fmt(x, spec):
    if isinstance(x, float) and math.isnan(x):
        return '-'.rjust(int(re.match(r'\d*', spec).group() or 0))
    return format(x, spec)


def main(argv=None):
    ap = argparse.ArgumentParser(
        description='Monte-Carlo check of the void ratio of a grainbreak run folder.')
    ap.add_argument('dir', help='finished run folder (summary.json, compression.csv, vtk/)')
    ap.add_argument('--points', type=int, default=2_000_000,
                    help='Monte-Carlo points per record (default 2000000)')
    ap.add_argument('--seed', type=int, default=1, help='random seed (default 1)')
    ap.add_argument('--records', help='comma-separated record indices (default all)')
    ap.add_argument('--e-tolerance', type=float, default=0.01,
                    help='bound on |void_ratio - e_mc| (default 0.01)')
    ap.add_argument('--hidden-limit', type=float, default=0.005,
                    help='bound on hidden_mc (default 0.005)')
    ap.add_argument('--csv', help='also write the table to this CSV file')
    ap.add_argument('--no-fail', action='store_true', help='exit 0 even if a record fails')
    args = ap.parse_args(argv)
    if args.points <= 0:
        ap.error('--points must be positive')
    if args.seed < 0:
        ap.error('--seed must be non-negative')

    d = args.dir
    try:
        if not os.path.isdir(d):
            raise InputError(f'{d}: no such run folder')
        cpath = os.path.join(d, 'compression.csv')
        spath = os.path.join(d, 'summary.json')
        rows = read_rows(cpath)
        summary = read_summary(spath)
        recs = parse_records(args.records, len(rows), cpath)
        for k in recs:  # fail early on a missing file, before any long computation
            vtu = os.path.join(d, 'vtk', f'particles_{k:04d}.vtu')
            if not os.path.isfile(vtu):
                raise InputError(f'{vtu}: no such file')
        if args.csv and not os.path.isdir(os.path.dirname(os.path.abspath(args.csv))):
            raise InputError(f'{args.csv}: its folder does not exist')
        cols = rows[0].keys()
        print(f'run folder: {d}')
        print(f'Monte-Carlo: {args.points} points per record, seed {args.seed} '
              f'(rng = default_rng([seed, record]))')
        print('e_mc = V_cell/(V_union + lost) - 1; e_nom = V_cell/sum(4/3 pi r^3) - 1; '
              'hidden_mc = (sum V - V_union)/sum V, sum V over whole spheres, so parts '
              'outside the cell (wall caps) count as hidden')
        print(f'pass: |void_ratio - e_mc| <= {args.e_tolerance} and hidden_mc <= '
              f'{args.hidden_limit}')
        absent = [c for c in ('void_ratio_nominal', 'void_ratio_spheres',
                              'hidden_volume_fraction', 'lost_volume_m3') if c not in cols]
        if absent:
            print(f'compression.csv lacks: {", ".join(absent)} (shown as -; lost taken as 0)')
        head = (f'{"rec":>3} {"n_sph":>6} {"e_rep":>8} {"e_mc":>8} {"±se":>7} {"|de|":>7} '
                f'{"e_nom":>8} {"e_nom_rep":>9} {"e_sph_rep":>9} {"hid_mc":>7} '
                f'{"hid_rep":>7} {"|dhid|":>7} {"lost_m3":>9} {"s":>5}  result')
        results, source = [], None
        for k in recs:
            r = check_record(d, rows, summary, k, args, spath)
            if r['_source'] != source:
                source = r['_source']
                print(f'cell geometry: {source}')
                print(head)
            results.append(r)
            print(f'{k:>3} {r["n_spheres"]:>6} {fmt(r["void_ratio"], "8.4f")} '
                  f'{r["e_mc"]:8.4f} {r["e_mc_se"]:7.4f} {fmt(r["abs_de"], "7.4f")} '
                  f'{r["e_nominal_script"]:8.4f} {fmt(r["void_ratio_nominal"], "9.4f")} '
                  f'{fmt(r["void_ratio_spheres"], "9.4f")} {r["hidden_mc"]:7.4f} '
                  f'{fmt(r["hidden_reported"], "7.4f")} {fmt(r["abs_dhidden"], "7.4f")} '
                  f'{r["lost_volume_m3"]:9.3g} {r["seconds"]:5.1f}  {r["result"]}',
                  flush=True)
            hc = r['height_csv_m']
            if not math.isnan(hc) and abs(hc - (r['top_m'] - r['bottom_m'])) > 1e-6 * hc:
                print(f'    note: cell height {r["top_m"] - r["bottom_m"]:.6g} m differs from '
                      f'height_m {hc:.6g} m of compression.csv')
        if args.csv:
            keys = [c for c in results[0] if not c.startswith('_')]
            try:
                with open(args.csv, 'w', newline='') as f:
                    w = csv.DictWriter(f, fieldnames=keys, extrasaction='ignore')
                    w.writeheader()
                    w.writerows(results)
            except OSError as exc:
                raise InputError(f'{args.csv}: cannot write ({exc})')
            print(f'wrote {args.csv}')
    except InputError as exc:
        print(f'check_volume.py: {exc}', file=sys.stderr)
        return 2
    n_fail = sum(r['result'] != 'pass' for r in results)
    print(f'{len(results) - n_fail}/{len(results)} records pass')
    return 0 if n_fail == 0 or args.no_fail else 1


if __name__ == '__main__':
    sys.exit(main())
