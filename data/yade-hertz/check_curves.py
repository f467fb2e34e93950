# Quick check of the YADE curves beside this file (plain python 3, no numpy):
# peak q, phi_peak = asin((s1-s3)/(s1+s3)) at the peak, secant E50 and the
# exponent n of E50 ~ sigma3^n fitted by least squares in log-log.
#   python3 check_curves.py            (prints a markdown table)
import csv, glob, math, os, re

here = os.path.dirname(os.path.abspath(__file__))

def load(path):
    with open(path) as f:
        r = csv.DictReader(f)
        return [{k: float(v) for k, v in row.items()} for row in r]

def check(rows):
    ip = max(range(len(rows)), key=lambda i: rows[i]['q_kPa'])
    pk = rows[ip]
    q50 = pk['q_kPa'] / 2
    e50 = None
    for a, b in zip(rows, rows[1:]):
        if a['q_kPa'] < q50 <= b['q_kPa']:
            t = (q50 - a['q_kPa']) / (b['q_kPa'] - a['q_kPa'])
            e50 = a['axial_strain'] + t * (b['axial_strain'] - a['axial_strain'])
            break
    end = rows[-1]
    phi = lambda r: math.degrees(math.asin((r['sigma1_kPa'] - r['sigma3_kPa']) /
                                           (r['sigma1_kPa'] + r['sigma3_kPa'])))
    ev = [r['volumetric_strain'] for r in rows]
    return dict(q_peak=pk['q_kPa'], eps_peak=pk['axial_strain'], phi_peak=phi(pk),
                e50=e50, E50=q50 / e50 / 1e3 if e50 else float('nan'),
                ev_max=max(ev), ev_end=end['volumetric_strain'],
                eps_end=end['axial_strain'], q_end=end['q_kPa'], phi_end=phi(end),
                s3_mean=sum(r['sigma3_kPa'] for r in rows) / len(rows), n=len(rows))

res = []
for p in sorted(glob.glob(os.path.join(here, 'yade_s*.csv')),
                key=lambda p: int(re.findall(r'yade_s(\d+)', p)[0])):
    s3 = int(re.findall(r'yade_s(\d+)', p)[0])
    res.append((s3, os.path.basename(p), check(load(p))))

print('| file | sigma3 [kPa] | rows | q_peak [kPa] | axial strain at peak | phi_peak [deg] '
      '| E50 [MPa] | max contraction | vol. strain at end | q at end [kPa] | phi at end [deg] |')
print('|---|---|---|---|---|---|---|---|---|---|---|')
for s3, name, c in res:
    print('| %s | %d | %d | %.1f | %.4f | %.2f | %.1f | %.4f | %.4f | %.1f | %.2f |' %
          (name, s3, c['n'], c['q_peak'], c['eps_peak'], c['phi_peak'], c['E50'],
           c['ev_max'], c['ev_end'], c['q_end'], c['phi_end']))
if len(res) >= 2:
    xs = [math.log(s3) for s3, _, _ in res]
    ys = [math.log(c['E50']) for _, _, c in res]
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    n = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
    print('\nE50 ~ sigma3^n over %d tests: n = %.3f' % (len(res), n))
