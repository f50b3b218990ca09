import json, sys
import numpy as np
rs=[r for r in map(json.loads,open(sys.argv[1])) if 'abs_error' in r]
by={}
for r in rs: by.setdefault(r['method'],{})[r['fault']]=r
common=set.intersection(*[set(v) for v in by.values()])
print(len(common),'common faults', sorted(common)[:5], '...')
for m,d in by.items():
    R=[d[f] for f in sorted(common)]
    E=np.array([[np.nan if x is None else x for x in r['e_k']] for r in R],float)
    Q=np.array([[np.nan if x is None else x for x in (r['error_over_crlb'] or [None]*7)] for r in R],float)
    cov=[r['covered'] for r in R if r.get('covered')]
    C=np.array(cov,float) if cov else None
    w=np.median([r['wall_s'] for r in R])
    print(f"| {m} | "+" | ".join(f"{x:.1f}" for x in np.nanmedian(E,0)[:6])+" | "+" ".join(f"{x:.1f}" for x in np.nanmedian(Q,0)[:6])+f" | {'–' if C is None else f'{100*C[:,:6].mean():.0f} %'} | {w:.1f} |")
