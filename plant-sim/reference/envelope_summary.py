"""Summary of an envelope campaign (docs/measurements.md, *The envelope campaign*): the
CSVs of `plant-sim sweep closed-loop --seeds K` (or their merged shards), given as
arguments; prints the faults by kind, delay region and model, and the worst ζ per estimator,
law, model (the plant's own or another preset's) and noise, for delays up to 0.65, up to
1.0 and beyond 1.0 of the App. D limit."""
import csv, glob, collections, sys
rows=[]
for f in sys.argv[1:]:
    rows+=list(csv.DictReader(open(f)))
print('runs', len(rows))
def region(d):
    d=float(d)
    return '≤0.65' if d<=0.65+1e-9 else ('≤1.0' if d<=1.0+1e-9 else '>1.0')
worst=collections.defaultdict(lambda: (9,None))
faults=collections.Counter(); fault_rows=[]
for r in rows:
    mism = 'own' if r['preset']==r['model'] else 'other'
    key=(r['estimator'], r['law'], r['noise_g_rms'], region(r['delay_over_limit']), mism)
    z = float(r['zeta']) if r['zeta'] else None
    if z is not None and z < worst[key][0]: worst[key]=(z, r)
    if r['fault']!='none':
        faults[(r['fault'], r['estimator'], r['law'], r['noise_g_rms'], r['delay_over_limit'], r['preset'], r['model'])]+=1
print('faults', sum(faults.values()))
for k,v in sorted(faults.items()): print(' ', k, v)
for est in ['observer','integrator']:
  for law in ['disp-vel','accel-vel']:
    for mism in ['own','other']:
      line=[]
      for n in ['0.002','0.006','0.012','0.03']:
        line.append('/'.join('%.3f'%worst[(est,law,n,reg,mism)][0] for reg in ['≤0.65','≤1.0','>1.0']))
      print(est, law, mism, ' | '.join(line))
nz = sum(1 for r in rows if not r['zeta'])
print('no zeta', nz)

c=collections.Counter()
for r in rows:
    if r['fault']!='none':
        reg = 'inside the limit' if float(r['delay_over_limit'])<=1.0+1e-9 else 'beyond the limit'
        c[(r['fault'], reg, 'own model' if r['preset']==r['model'] else 'other model', r['estimator'])]+=1
for k,v in sorted(c.items()): print(k,v)
